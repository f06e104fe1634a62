# One image for every role of the formation (router, world, recorder, robots, sweeps).
#   docker build -f docker/Dockerfile -t formation-zenoh:0.1.0 .     (from the repository root)
#
# BASE: any Debian-like image with Python 3.11 and its venv module; the default is the official
# slim image. The compose test builds on a base made without a registry (debootstrap, then
# `podman import`: docs/deployment.md) and passes it as --build-arg BASE=...
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

# The package goes into a virtual environment, the same on either base (a Debian base's own
# Python refuses pip installs, PEP 668); its bin/ first on PATH gives `formation`, `python`
# and `dask` to the services and their healthchecks.
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/formation \
    PATH=/opt/formation/bin:$PATH

WORKDIR /src
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY protocol ./protocol
COPY world ./world
COPY formation ./formation
# docker/wheels: empty in the repository (pip then installs from the package index); wheels
# put there (`pip wheel`, docs/deployment.md) are installed with no index at all: a build
# without network.
COPY docker/wheels /wheels
# The wheel pins eclipse-zenoh==1.10.2 (pyproject); the router image, if used instead of
# `formation router`, must be eclipse/zenoh:1.10.2 to match.
# the `dask` extra: the sweep's Dask executor, scheduler and workers (compose profile "sweep")
RUN python3 -m venv "$VIRTUAL_ENV" \
    && if ls /wheels/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /wheels; fi \
    && pip install "$@" ".[dask]" \
    && rm -rf /src /wheels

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
