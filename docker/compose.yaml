# The formation as containers: a zenoh router, the world server, the recorder and one
# container per robot of the paper's scenario, all in client mode through the router, with
# user/password authentication and a default-deny access control list generated per run.
# Each service gets only its own secret (compose `secrets:`, under /run/secrets/): a process
# its own client config, the router its config and the credentials; no service sees another's.
#
#   cd docker && cp .env.example .env        # optional: faults, run id, speed
#   docker compose --profile deploy run --rm deploy   # the secrets, into ./secrets (fresh
#                                                     # passwords; again for a new run id)
#   docker compose up --build                # paper-triangle in real time; MCAP in the
#                                            # "recordings" volume (/data/<run id>.mcap)
#   docker compose --profile sweep up sweep  # a sweep on a Dask scheduler and workers
#   docker compose --profile sweep run --rm sweep sweep --latency 0 0.5 --loss 0 0.2 \
#     --seeds 1 --executor dask --address tcp://sweep-scheduler:8786 --shared-out --out /data/s
#
# Validate without a Docker engine: docker-compose -f docker/compose.yaml config

x-image: &image
  image: formation-zenoh:0.1.0
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      # the image's base (docker/Dockerfile): the official slim Python 3.11 unless given, e.g.
      # a base made without a registry (debootstrap + podman import, docs/deployment.md)
      BASE: ${FORMATION_BASE_IMAGE:-python:3.11-slim-bookworm}

# Fault settings, read by the container's entrypoint (docker/entrypoint.sh); empty: none.
x-faults: &faults
  FORMATION_SEED: ${FORMATION_SEED:-}
  FORMATION_DURATION: ${FORMATION_DURATION:-}
  FORMATION_LATENCY: ${FORMATION_LATENCY:-}
  FORMATION_JITTER: ${FORMATION_JITTER:-}
  FORMATION_LOSS: ${FORMATION_LOSS:-}
  FORMATION_BURST: ${FORMATION_BURST:-}
  FORMATION_PARTITION: ${FORMATION_PARTITION:-}

x-process: &process
  <<: *image
  restart: "no"
  depends_on:
    router:
      condition: service_healthy
  # The probes' own start-up (python + zenoh) is ~0.3 s; a process is healthy when its
  # liveliness token is seen through the router with its own credentials.
  healthcheck: &health
    interval: 5s
    timeout: 8s
    retries: 3
    start_period: 20s

services:
  # One-shot, before `up` (profile "deploy"): the router config, the credentials and one
  # client config per process, fresh random passwords, into ./secrets on the host (files 0600,
  # owned by the image's user, uid 10001, who alone reads them in the services). The router's
  # config names the credentials where its secret is mounted (/run/secrets).
  deploy:
    <<: *image
    profiles: [deploy]
    restart: "no"
    user: root  # to hand the files to the image's user, on a host folder of any owner
    entrypoint: [sh, -c]
    command:
      - >-
        formation deploy ${FORMATION_SCENARIO:-paper-triangle}
        --run-id ${FORMATION_RUN_ID:-paper} --out /secrets --mount /run/secrets
        --connect tcp/router:7447
        && chown -R formation:formation /secrets && chmod 0700 /secrets
    volumes:
      - ./secrets:/secrets
    healthcheck:
      test: ["CMD", "test", "-s", "/secrets/router.json5"]
      interval: 2s
      retries: 3

  # The router from the Python package. The eclipse/zenoh:1.10.2 image (the wheel's zenoh
  # version) can take its place: image: eclipse/zenoh:1.10.2, command: -c /run/secrets/router.json5
  router:
    <<: *image
    restart: "no"
    command: [router, --config, /run/secrets/router.json5]
    secrets:
      - source: router
        target: router.json5
      - source: credentials
        target: credentials.txt
    ports:
      - "${FORMATION_ROUTER_PORT:-7447}:7447"
    # Healthchecks with spaces in an argument are in the shell form: podman's Docker API
    # splits an exec form's arguments at spaces (podman 4.3; tests/compose_engine.py).
    healthcheck:
      test:
        - CMD-SHELL
        - python -c "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"
      interval: 2s
      timeout: 3s
      retries: 10
      start_period: 5s

  world:
    <<: *process
    command:
      - world
      - ${FORMATION_SCENARIO:-paper-triangle}
      - --run-id
      - ${FORMATION_RUN_ID:-paper}
      - --realtime
      - ${FORMATION_REALTIME:-1}
      - --mode
      - client
      - --connect
      - tcp/router:7447
    environment:
      <<: *faults
      ZENOH_CONFIG: /run/secrets/world.json5
    secrets:
      - source: world
        target: world.json5
    healthcheck:
      <<: *health
      test: [CMD, formation, health, --run-id, "${FORMATION_RUN_ID:-paper}", --role, world, --id, world]

  recorder:
    <<: *process
    command:
      - recorder
      - ${FORMATION_SCENARIO:-paper-triangle}
      - --run-id
      - ${FORMATION_RUN_ID:-paper}
      - --out
      - /data/${FORMATION_RUN_ID:-paper}.mcap
      - --mode
      - client
      - --connect
      - tcp/router:7447
    environment:
      <<: *faults
      ZENOH_CONFIG: /run/secrets/recorder.json5
    secrets:
      - source: recorder
        target: recorder.json5
    volumes:
      - recordings:/data
    healthcheck:
      <<: *health
      test: [CMD, formation, health, --run-id, "${FORMATION_RUN_ID:-paper}", --role, recorder, --id, recorder]

  leader:
    <<: *process
    command:
      - agent
      - ${FORMATION_SCENARIO:-paper-triangle}
      - --robot
      - leader
      - --run-id
      - ${FORMATION_RUN_ID:-paper}
      - --mode
      - client
      - --connect
      - tcp/router:7447
    environment:
      <<: *faults
      ZENOH_CONFIG: /run/secrets/leader.json5
    secrets:
      - source: leader
        target: leader.json5
    healthcheck:
      <<: *health
      test: [CMD, formation, health, --run-id, "${FORMATION_RUN_ID:-paper}", --role, agent, --id, leader]

  f1:
    <<: *process
    command:
      - agent
      - ${FORMATION_SCENARIO:-paper-triangle}
      - --robot
      - f1
      - --run-id
      - ${FORMATION_RUN_ID:-paper}
      - --mode
      - client
      - --connect
      - tcp/router:7447
    environment:
      <<: *faults
      ZENOH_CONFIG: /run/secrets/f1.json5
    secrets:
      - source: f1
        target: f1.json5
    healthcheck:
      <<: *health
      test: [CMD, formation, health, --run-id, "${FORMATION_RUN_ID:-paper}", --role, agent, --id, f1]

  f2:
    <<: *process
    command:
      - agent
      - ${FORMATION_SCENARIO:-paper-triangle}
      - --robot
      - f2
      - --run-id
      - ${FORMATION_RUN_ID:-paper}
      - --mode
      - client
      - --connect
      - tcp/router:7447
    environment:
      <<: *faults
      ZENOH_CONFIG: /run/secrets/f2.json5
    secrets:
      - source: f2
        target: f2.json5
    healthcheck:
      <<: *health
      test: [CMD, formation, health, --run-id, "${FORMATION_RUN_ID:-paper}", --role, agent, --id, f2]

  # A study on containers (profile "sweep", not started by `up`): a Dask scheduler, workers
  # built from this image, and the sweep as the scheduler's client. A worker takes cells up to
  # its `processes` resource (a paper-triangle cell is 6 processes: launcher, world, recorder,
  # 3 robots); each cell's processes talk on that worker's loopback. Runs write to the shared
  # "recordings" volume (/data/sweep), so the sweep passes --shared-out.
  #   docker compose --profile sweep up --scale sweep-worker=3 sweep   # it and what it needs
  # Another study:
  #   docker compose --profile sweep run --rm sweep sweep s-curve --set control.k_l=1,2 \
  #     --executor dask --address tcp://sweep-scheduler:8786 --shared-out --out /data/s
  sweep-scheduler:
    <<: *image
    profiles: [sweep]
    restart: "no"
    entrypoint: [dask, scheduler]
    command: [--host, 0.0.0.0, --port, "8786", --no-dashboard]
    healthcheck:
      test:
        - CMD-SHELL
        - python -c "import socket; socket.create_connection(('127.0.0.1', 8786), 2).close()"
      interval: 2s
      timeout: 3s
      retries: 10
      start_period: 5s

  sweep-worker:
    <<: *image
    profiles: [sweep]
    restart: "no"
    entrypoint: [dask, worker]
    command:
      - tcp://sweep-scheduler:8786
      - --nthreads
      - "${FORMATION_SWEEP_CELLS:-2}"
      - --resources
      - processes=${FORMATION_SWEEP_PROCESSES:-12}
      - --no-dashboard
      - --local-directory
      - /tmp/dask
    environment:
      DASK_DISTRIBUTED__WORKER__DAEMON: "False"  # cells spawn processes (dask/distributed#2142)
    depends_on:
      sweep-scheduler:
        condition: service_healthy
    volumes:
      - recordings:/data
    healthcheck:
      # healthy when the scheduler lists a worker on this container's address
      test:
        - CMD-SHELL
        - python -c "import socket; from distributed import Client; h = socket.gethostbyname(socket.gethostname()); c = Client('tcp://sweep-scheduler:8786', timeout=5); assert any(w['host'] == h for w in c.scheduler_info()['workers'].values())"
      interval: 5s
      timeout: 10s
      retries: 5
      start_period: 10s

  sweep:
    <<: *image
    profiles: [sweep]
    restart: "no"
    command:
      - sweep
      - ${FORMATION_SCENARIO:-paper-triangle}
      - --executor
      - dask
      - --address
      - tcp://sweep-scheduler:8786
      - --shared-out
      - --out
      - /data/sweep
    depends_on:
      sweep-worker:
        condition: service_healthy
    volumes:
      - recordings:/data
    healthcheck:
      test: ["CMD", "formation", "scenarios"]
      interval: 30s
      retries: 3

volumes:
  recordings:

# What `docker compose --profile deploy run --rm deploy` writes (formation deploy's layout):
# each service above is given only its own.
secrets:
  router:
    file: ./secrets/router.json5
  credentials:
    file: ./secrets/credentials.txt
  world:
    file: ./secrets/clients/world.json5
  recorder:
    file: ./secrets/clients/recorder.json5
  leader:
    file: ./secrets/clients/leader.json5
  f1:
    file: ./secrets/clients/f1.json5
  f2:
    file: ./secrets/clients/f2.json5
