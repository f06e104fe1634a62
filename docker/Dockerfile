# One image for every role of the formation (router, world, recorder, robots, sweeps).
#   docker build -f docker/Dockerfile -t formation-zenoh:0.1.0 .     (from the repository root)
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY protocol ./protocol
COPY world ./world
COPY formation ./formation
# The wheel pins eclipse-zenoh==1.10.2 (pyproject); the router image, if used instead of
# `formation router`, must be eclipse/zenoh:1.10.2 to match.
# the `dask` extra: the sweep's Dask executor, scheduler and workers (compose profile "sweep")
RUN pip install .[dask] && rm -rf /src

COPY docker/entrypoint.sh /usr/local/bin/formation-entrypoint
RUN chmod 0755 /usr/local/bin/formation-entrypoint \
    && useradd --create-home --uid 10001 --user-group formation \
    && mkdir -p /config /data \
    && chown formation:formation /config /data

USER formation
WORKDIR /data
EXPOSE 7447
ENTRYPOINT ["formation-entrypoint"]
CMD ["--help"]
