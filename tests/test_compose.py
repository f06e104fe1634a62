"""The container deployment (docker/): the compose file validates, holds what it must, and runs.

``docker-compose config`` (Debian's docker-compose package) validates and resolves the file; the
resolved file is read as data with the YAML library that docker-compose itself runs on (its own
interpreter), so that this project needs no YAML dependency. There is no Docker engine here, but
podman is one: the tests at the end build the image and bring the compose file up with it, as
written, through docker-compose (tests/compose_engine.py, docs/deployment.md).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from formation import deploy
from tests import compose_engine
from tests.test_router import RouterProcess, free_port, wait_for

REPO = Path(__file__).resolve().parents[1]
DOCKER = REPO / "docker"
COMPOSE = DOCKER / "compose.yaml"
ROUTER = "tcp/router:7447"
SECRETS = "/run/secrets"  # where compose mounts a service's secrets
PROCESS_USERS = {
    "world": "world",
    "recorder": "recorder",
    "leader": "leader",
    "f1": "f1",
    "f2": "f2",
}

COMPOSE_BIN = shutil.which("docker-compose")
needs_compose = pytest.mark.skipif(
    COMPOSE_BIN is None,
    reason="docker-compose is not installed (Debian package docker-compose; .ci/run installs it)",
)


def compose_config(*args: str, env: dict[str, str] | None = None) -> dict:
    """``docker-compose -f docker/compose.yaml [ARGS] config``, resolved, as a dict."""
    assert COMPOSE_BIN is not None
    clean = {k: v for k, v in os.environ.items() if not k.startswith("FORMATION_")}
    out = subprocess.run(
        [COMPOSE_BIN, "-f", str(COMPOSE), *args, "config"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**clean, **(env or {})},
        check=False,
    )
    assert out.returncode == 0, out.stderr
    interpreter = Path(COMPOSE_BIN).read_text(errors="replace").splitlines()[0].removeprefix("#!")
    as_json = subprocess.run(
        [
            *interpreter.split(),
            "-c",
            "import json, sys, yaml; json.dump(yaml.safe_load(sys.stdin), sys.stdout)",
        ],
        input=out.stdout,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(as_json.stdout)


@pytest.fixture(scope="module")
def resolved() -> dict:
    if COMPOSE_BIN is None:
        pytest.skip("docker-compose is not installed")
    return compose_config()


@needs_compose
def test_compose_file_validates_and_has_every_role(resolved: dict) -> None:
    services = resolved["services"]
    assert {"router", "world", "recorder", "leader", "f1", "f2", "deploy"} <= set(services)
    for name, service in services.items():
        assert service.get("healthcheck", {}).get("test"), f"{name} has no healthcheck"
        assert service["image"] == services["router"]["image"], "one image for every role"
    assert services["sweep"]["profiles"] == ["sweep"]  # not started by `up`


@needs_compose
def test_every_process_is_a_client_of_the_router_with_its_own_credentials(resolved: dict) -> None:
    services = resolved["services"]
    robots, leader = deploy.scenario_robots("paper-triangle")
    assert set(robots) <= set(services), "one service per robot of the paper's scenario"
    users = {p.user for p in deploy.principals("paper", robots, leader)}
    for name, user in PROCESS_USERS.items():
        service = services[name]
        command = service["command"]
        assert command[command.index("--mode") + 1] == "client", name
        assert command[command.index("--connect") + 1] == ROUTER, name
        assert service["environment"]["ZENOH_CONFIG"] == f"{SECRETS}/{user}.json5"
        assert user in users
        assert service["depends_on"]["router"]["condition"] == "service_healthy"
        assert "formation" in service["healthcheck"]["test"], name
    agents = [services[r]["command"] for r in robots]
    assert [c[c.index("--robot") + 1] for c in agents] == robots
    world = services["world"]["command"]
    assert world[world.index("--realtime") + 1] == "1"
    assert services["router"]["command"] == [
        "router",
        "--config",
        f"{SECRETS}/{deploy.ROUTER_FILE}",
    ]


def _secrets(service: dict) -> dict[str, str]:
    """A service's secrets: where it sees each (its path under /run/secrets) -> its source."""
    out = {}
    for s in service.get("secrets", []):
        s = {"source": s} if isinstance(s, str) else s
        out[f"{SECRETS}/{s.get('target', s['source'])}"] = s["source"]
    return out


@needs_compose
def test_each_service_gets_only_its_own_secret(resolved: dict, tmp_path: Path) -> None:
    """Compose ``secrets:`` per service (docs/deployment.md): a process its own client config,
    the router its config and the credentials; no volume or folder with the secrets is mounted
    in any service but the one-shot ``deploy`` that writes them; and the secrets' files are
    the ones ``formation deploy`` writes, where the router's config names the credentials."""
    services, secrets = resolved["services"], resolved["secrets"]
    folder = Path(secrets["credentials"]["file"]).parent
    assert folder == DOCKER / "secrets"
    deploy_cmd = " ".join(services["deploy"]["command"])
    assert "--out /secrets" in deploy_cmd and f"--mount {SECRETS}" in deploy_cmd
    assert services["deploy"]["profiles"] == ["deploy"]  # run before `up`, not by it
    expected = {name: {f"{SECRETS}/{user}.json5": user} for name, user in PROCESS_USERS.items()}
    expected["router"] = {
        f"{SECRETS}/{deploy.ROUTER_FILE}": "router",
        f"{SECRETS}/{deploy.CREDENTIALS_FILE}": "credentials",
    }
    for name, service in services.items():
        assert _secrets(service) == expected.get(name, {}), name
        if name != "deploy":
            mounted = [v.split(":", 1)[0] for v in _volumes(service)]
            assert not [m for m in mounted if m in ("config", str(folder))], (name, mounted)
    # no two services share a secret; a robot's is not another robot's
    sources = [src for service in services.values() for src in _secrets(service).values()]
    assert len(sources) == len(set(sources)) == len(secrets)
    # the files are formation deploy's: generate into a folder like ./secrets and compare
    out = tmp_path / "secrets"
    assert deploy.main(["paper-triangle", "--out", str(out), "--mount", SECRETS]) == 0
    for source, spec in secrets.items():
        path = out / Path(spec["file"]).relative_to(folder)
        assert path.is_file(), source
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, source
    router_cfg = json.loads((out / deploy.ROUTER_FILE).read_text())
    credentials = router_cfg["transport"]["auth"]["usrpwd"]["dictionary_file"]
    assert credentials in expected["router"]  # the router sees its credentials there
    for name, user in PROCESS_USERS.items():  # each client file holds its own user only
        client = json.loads((out / deploy.CLIENTS_DIR / f"{user}.json5").read_text())
        assert client["transport"]["auth"]["usrpwd"]["user"] == user, name


def _volumes(service: dict) -> list[str]:
    out = []
    for v in service.get("volumes", []):
        out.append(v if isinstance(v, str) else f"{v['source']}:{v['target']}")
    return out


@needs_compose
def test_recording_lands_on_a_named_volume(resolved: dict) -> None:
    recorder = resolved["services"]["recorder"]
    out = recorder["command"][recorder["command"].index("--out") + 1]
    assert out.startswith("/data/") and out.endswith(".mcap")
    assert any(v.startswith("recordings:/data") for v in _volumes(recorder))
    assert "recordings" in resolved["volumes"]


@needs_compose
def test_fault_settings_come_from_the_environment() -> None:
    env = {"FORMATION_LATENCY": "0.25", "FORMATION_LOSS": "0.1", "FORMATION_RUN_ID": "demo"}
    services = compose_config(env=env)["services"]
    for name in PROCESS_USERS:
        environment = services[name]["environment"]
        assert environment["FORMATION_LATENCY"] == "0.25", name
        assert environment["FORMATION_LOSS"] == "0.1", name
        assert "demo" in services[name]["command"], name
    assert "/data/demo.mcap" in services["recorder"]["command"]


@needs_compose
def test_env_example_is_a_valid_env_file() -> None:
    services = compose_config("--env-file", str(DOCKER / ".env.example"))["services"]
    assert "paper-triangle" in services["world"]["command"]
    assert services["world"]["environment"]["FORMATION_LATENCY"] == ""


def test_entrypoint_appends_fault_flags_to_process_commands(tmp_path: Path) -> None:
    stub = tmp_path / "formation"
    stub.write_text('#!/bin/sh\nfor a in "$@"; do printf "%s\\n" "$a"; done\n')
    stub.chmod(0o755)
    env = {
        "PATH": f"{tmp_path}:{os.environ['PATH']}",
        "FORMATION_LATENCY": "0.25",
        "FORMATION_BURST": "0.05,0.5",
        "FORMATION_LOSS": "",
    }

    def run(*args: str) -> list[str]:
        out = subprocess.run(
            ["sh", str(DOCKER / "entrypoint.sh"), *args],
            env=env,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.splitlines()

    assert run("world", "paper-triangle", "--run-id", "x") == [
        "world",
        "paper-triangle",
        "--run-id",
        "x",
        "--latency",
        "0.25",
        "--burst",
        "0.05,0.5",
    ]
    assert run("router", "--config", "/config/router.json5") == [
        "router",
        "--config",
        "/config/router.json5",
    ]


def test_dockerfile_is_slim_python_311_non_root_one_image() -> None:
    text = (DOCKER / "Dockerfile").read_text()
    # the official slim image unless the build is given another base (the engine test's)
    assert re.search(r"^ARG BASE=python:3\.11-slim", text, re.MULTILINE)
    assert re.findall(r"^FROM (\S+)", text, re.MULTILINE) == ["${BASE}"]
    users = re.findall(r"^USER (\S+)", text, re.MULTILINE)
    assert users and users[-1] not in ("root", "0")
    assert re.search(r"pip install .*\"\.\[dask\]\"", text)  # the package, from the source
    assert "entrypoint.sh" in text
    pyproject = (REPO / "pyproject.toml").read_text()
    assert '"eclipse-zenoh==1.10.2"' in pyproject
    assert "eclipse/zenoh:1.10.2" in COMPOSE.read_text()  # the matching router image


@pytest.mark.parametrize("name", ["router.json5", "client.json5"])
def test_static_zenoh_configs_load_with_multicast_scouting_off(name: str) -> None:
    config = zenoh.Config.from_file(str(DOCKER / "zenoh" / name))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    mode = json.loads(config.get_json("mode"))
    assert mode == name.removesuffix(".json5")
    if mode == "client":
        assert json.loads(config.get_json("connect/endpoints")) == [ROUTER]


@needs_compose
def test_every_formation_command_the_compose_file_uses_exists(resolved: dict) -> None:
    from formation import cli

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    known = set(sub.choices)
    used = set()
    for service in resolved["services"].values():
        if service.get("entrypoint"):  # not `formation` (the sweep profile's Dask processes)
            continue
        used.add(service["command"][0])
        test = service["healthcheck"]["test"]
        if "formation" in test:
            used.add(test[test.index("formation") + 1])
    assert used - known == set(), f"commands missing from the CLI: {sorted(used - known)}"


@pytest.mark.multiprocess
def test_formation_router_passes_its_flags_through_the_cli() -> None:
    """`formation router --listen E` (the compose file's router command) reaches the router."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "formation.cli", "router", "--listen", endpoint],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        handle = RouterProcess(proc)
        assert endpoint in handle.wait_line("listening on")
        assert handle.stop() == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        assert proc.stderr is not None
        proc.stderr.close()


@needs_compose
@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_the_services_run_each_with_only_its_own_secret(tmp_path: Path) -> None:
    """Each service's command from the resolved compose file, run through the image's
    entrypoint as a process whose ``/run/secrets`` (a folder of its own standing in for the
    mount) holds only the secrets compose gives it: the router and the five processes of a short
    run complete it, every process exits 0 and the log holds every tick. Only the addresses
    change: ``router`` -> 127.0.0.1 on a free port, ``/data`` -> a folder here."""
    from formation.world.mcaplog import read_log

    resolved = compose_config(env={"FORMATION_REALTIME": "10", "FORMATION_RUN_ID": "cmp"})
    services, secrets = resolved["services"], resolved["secrets"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    mounts = {name: tmp_path / name for name in ("router", *PROCESS_USERS)}
    # the deploy service's command, into a folder like ./secrets, its router seeing its own
    # mount (the router's stand-in folder) and the clients the router's address
    words = services["deploy"]["command"][0].split("&&")[0].split()
    assert words[:2] == ["formation", "deploy"]
    args = [
        {"/secrets": str(tmp_path / "secrets"), SECRETS: str(mounts["router"])}.get(w, w)
        for w in words[2:]
    ]
    args = [endpoint if w == ROUTER else w for w in args]
    assert deploy.main([*args, "--listen", endpoint]) == 0
    folder = Path(secrets["credentials"]["file"]).parent
    for name, where in mounts.items():
        where.mkdir(mode=0o700)
        for target, source in _secrets(services[name]).items():
            src = tmp_path / "secrets" / Path(secrets[source]["file"]).relative_to(folder)
            shutil.copy2(src, where / Path(target).name)
    assert sorted(os.listdir(mounts["f1"])) == ["f1.json5"]  # nothing of anyone else's

    def argv_env(name: str) -> tuple[list[str], dict[str, str]]:
        def local(word: str) -> str:
            word = word.replace(SECRETS, str(mounts[name])).replace("/data/", f"{tmp_path}/")
            return endpoint if word == ROUTER else word

        env = {k: local(str(v)) for k, v in services[name].get("environment", {}).items()}
        env.update(
            FORMATION_DURATION="3", PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}"
        )
        base = {k: v for k, v in os.environ.items() if not k.startswith(("FORMATION_", "ZENOH_"))}
        cmd = ["sh", str(DOCKER / "entrypoint.sh"), *map(local, services[name]["command"])]
        return cmd, {**base, **env}

    procs: dict[str, subprocess.Popen] = {}
    cmd, env = argv_env("router")
    router = RouterProcess(
        subprocess.Popen(
            cmd, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
    )
    try:
        router.wait_line("listening on")
        for name in PROCESS_USERS:
            cmd, env = argv_env(name)
            fh = open(tmp_path / f"{name}.log", "wb")
            procs[name] = subprocess.Popen(
                cmd, env=env, cwd=tmp_path, stdout=fh, stderr=subprocess.STDOUT
            )
            fh.close()
        codes = {name: p.wait(timeout=90) for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)
        router.stop()
        assert router.proc.stderr is not None
        router.proc.stderr.close()
    logs = {n: (tmp_path / f"{n}.log").read_text()[-600:] for n in procs}
    assert codes == dict.fromkeys(PROCESS_USERS, 0), logs
    log = read_log(str(tmp_path / "cmp.mcap"))
    assert [round(t) for t, _ in log.channels["/world/poses"]] == [0, 1, 2, 3]


# -- the compose file brought up by a real engine ----------------------------------------------
# podman as root (tests/compose_engine.py): the image built from docker/Dockerfile on a base
# made without a registry, with the project's wheels fetched here; docker-compose drives the
# compose file as written through podman's Docker API. A short paper-triangle, its MCAP read
# back by two readers and compared with `formation run`'s; a robot container killed and
# restarted mid-run; the sweep profile's Dask cluster. The steps' wall times: TIMES, printed.

ENGINE_WHY = compose_engine.why_not()
PROJECT = "formationtest"
IMAGE = "formation-zenoh:0.1.0"  # the compose file's image
SEED, DURATION = "3", "20"  # a short paper-triangle: 21 ticks
EXPECTED_SECRETS = {
    "router": {f"{SECRETS}/{deploy.ROUTER_FILE}", f"{SECRETS}/{deploy.CREDENTIALS_FILE}"},
    **{name: {f"{SECRETS}/{user}.json5"} for name, user in PROCESS_USERS.items()},
}


@pytest.fixture(scope="module")
def engine(tmp_path_factory) -> Iterator[compose_engine.Compose]:
    """podman's Docker API and the project's image, built by `docker-compose build`."""
    if ENGINE_WHY is not None:
        pytest.skip(ENGINE_WHY)
    work = tmp_path_factory.mktemp("engine")
    podman = compose_engine.Podman(work)
    base = podman.base_image()
    compose_file = compose_engine.build_context(work / "ctx")
    podman.start_service()
    c = compose_engine.Compose(podman, compose_file, PROJECT, base)
    try:
        c("down", "-v", "--remove-orphans", check=False)  # a run killed before its own down
        # the image of the same context and base, from an earlier session: reused (tagged)
        cached = (
            f"localhost/formation-zenoh-cache:{compose_engine.context_digest(work / 'ctx', base)}"
        )
        if podman.image_exists(cached):
            podman("tag", cached, f"docker.io/library/{IMAGE}")  # compat API: short names
            compose_engine.TIMES["image build"] = 0.0
        else:
            t0 = time.monotonic()
            c("build", timeout=1800)
            compose_engine.TIMES["image build"] = round(time.monotonic() - t0, 1)
            podman("tag", IMAGE, cached)
        yield c
    finally:
        c("--profile", "sweep", "down", "-v", "--remove-orphans", check=False)
        podman.stop_service()
        print(f"\ncompose test wall times [s]: {compose_engine.TIMES}", file=sys.stderr)
        (compose_engine.CACHE / "times.json").write_text(json.dumps(compose_engine.TIMES) + "\n")


@pytest.fixture
def stack(engine: compose_engine.Compose) -> Iterator[compose_engine.Compose]:
    """The engine with the healthchecks driven; `down -v` after the test whatever happened."""
    health = compose_engine.HealthDriver(engine.podman, PROJECT)
    health.start()
    engine.health = health
    try:
        yield engine
    finally:
        health.stop()
        engine("--profile", "sweep", "down", "-v", "--remove-orphans", check=False)


def _deploy_and_up(c: compose_engine.Compose, env: dict[str, str]) -> dict[str, dict]:
    """The deploy profile's secrets, then `up -d`: the containers, by service."""
    c("--profile", "deploy", "run", "--rm", "-T", "deploy", env=env)
    secrets = c.file.parent / "secrets"
    clients = secrets / deploy.CLIENTS_DIR
    files = [secrets / deploy.ROUTER_FILE, secrets / deploy.CREDENTIALS_FILE,
             *(clients / f"{u}.json5" for u in PROCESS_USERS.values())]  # fmt: skip
    for f in files:  # handed to the image's user, readable by it alone
        st = f.stat()
        assert (st.st_uid, stat.S_IMODE(st.st_mode)) == (10001, 0o600), f
    t0 = time.monotonic()
    c("up", "-d", env=env, timeout=600)
    compose_engine.TIMES.setdefault("up -d", round(time.monotonic() - t0, 1))
    return c.containers()


def _check_gate_and_secrets(c: compose_engine.Compose, containers: dict[str, dict]) -> None:
    """Every process started only once the router's healthcheck had passed; each container
    mounts only its own secrets; all are on the project's network, which the DNS names."""
    assert set(containers) == {"router", *PROCESS_USERS}
    healthy = [t for t, name, code, _ in c.health.results if name == "router" and code == 0]
    assert healthy, f"the router never passed its healthcheck: {c.health.results}"
    for name, info in containers.items():
        mounts = {m["Destination"] for m in info["Mounts"]}
        assert {m for m in mounts if m.startswith(SECRETS)} == EXPECTED_SECRETS[name], name
        assert set(info["NetworkSettings"]["Networks"]) == {f"{PROJECT}_default"}, name
        if name != "router":
            started = _wall(info["State"]["StartedAt"])
            assert started > healthy[0], f"{name} started before the router was healthy"


def _wall(stamp: str) -> float:
    """podman's RFC 3339 time with nanoseconds, as a Unix time."""
    from datetime import datetime

    date, _, rest = stamp.partition(".")
    frac = "".join(ch for ch in rest[:9] if ch.isdigit())
    zone = rest[len(frac):].strip() or "Z"  # fmt: skip
    zone = zone.replace("Z", "+00:00").split(" ")[0]
    return datetime.fromisoformat(f"{date}.{frac[:6]}{zone}").timestamp()


def _reference(tmp_path: Path, *extra: str) -> Path:
    """The same scenario by `formation run` on this machine (lockstep, same seed)."""
    out = tmp_path / "ref"
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", "paper-triangle", "--seed", SEED,
         "--duration", DURATION, "--out", str(out), *extra],
        capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def _compared(summary) -> dict:
    """What a run's summary says of the formation (not where or how it was recorded)."""
    keep = ("leader", "followers", "t_start", "t_end", "final_e_F", "max_e_F",
            "time_to_converge", "collisions", "min_spacing", "min_spacing_pair", "messages",
            "modes", "handover", "faults", "ticks_missing", "switch_times")  # fmt: skip
    data = json.loads(summary.to_json())
    return {k: data[k] for k in keep}


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_compose_up_runs_the_scenario_in_containers(
    stack: compose_engine.Compose, tmp_path: Path
) -> None:
    from formation.world.mcaplog import read_log

    from formation.review import load_run
    from tests.test_repair import foxglove_read, mcap_messages

    c = stack
    env = {"FORMATION_RUN_ID": "cmp", "FORMATION_SEED": SEED, "FORMATION_DURATION": DURATION,
           "FORMATION_REALTIME": "4", "FORMATION_ROUTER_PORT": str(free_port())}  # fmt: skip
    t0 = time.monotonic()
    containers = _deploy_and_up(c, env)
    _check_gate_and_secrets(c, containers)
    codes = {name: c.wait_exited(name, timeout=300) for name in PROCESS_USERS}
    compose_engine.TIMES["compose run"] = round(time.monotonic() - t0, 1)
    assert codes == dict.fromkeys(PROCESS_USERS, 0), {n: c.logs(n)[-800:] for n in codes}
    assert c.containers()["router"]["State"]["Running"]  # until `down`
    mcap = tmp_path / "cmp.mcap"
    shutil.copy2(c.volume("recordings") / "cmp.mcap", mcap)
    c("down", "-v")
    assert c.leftovers() == {"containers": [], "networks": [], "volumes": []}

    # the log reads back with the standard reader and with Foxglove's
    standard = mcap_messages(mcap)
    foxglove = foxglove_read(mcap)
    assert foxglove["messages"] == len(standard)
    counts: dict[str, int] = {}
    for topic, _, _ in standard:
        counts[topic] = counts.get(topic, 0) + 1
    assert foxglove["channels"] == counts
    assert counts["/world/poses"] == int(DURATION) + 1
    # the same run as `formation run`'s: the same poses at every tick, the same summary
    ref = _reference(tmp_path)
    here, there = read_log(str(mcap)), read_log(str(ref / "run.mcap"))
    assert here.channels["/world/poses"] == there.channels["/world/poses"]
    ours, theirs = load_run(str(mcap)).summary, load_run(str(ref / "run.mcap")).summary
    assert _compared(ours) == _compared(theirs)


def _wait_health(c: compose_engine.Compose, service: str, count: int = 1, timeout: float = 180):
    """Until ``count`` containers of ``service`` have passed their healthcheck."""
    assert c.health is not None

    def passed() -> bool:
        ok = {cid for _, name, code, cid in c.health.results if name == service and code == 0}
        return len(ok) >= count

    wait_for(passed, timeout, f"{count} healthy {service} container(s)", poll=0.5)


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_a_robot_container_killed_and_restarted_rejoins_the_run(
    stack: compose_engine.Compose, tmp_path: Path
) -> None:
    """The restart story on containers: f1's container SIGKILLed mid-run (`docker-compose
    kill`), then started again (`docker-compose start`): the world goes on without it (its
    liveliness is gone, so it is not waited for), the new process rejoins through the start
    handshake and answers every tick to the end; every process exits 0."""
    from formation.world.mcaplog import read_log

    from formation.review import load_run

    c = stack
    env = {"FORMATION_RUN_ID": "flt", "FORMATION_SEED": SEED, "FORMATION_DURATION": "60",
           "FORMATION_REALTIME": "2", "FORMATION_ROUTER_PORT": str(free_port())}  # fmt: skip
    containers = _deploy_and_up(c, env)
    _check_gate_and_secrets(c, containers)
    # f1 has acted on tick 1: its log says so (deterministic: this seed switches Fig. 2 at 1 s)
    wait_for(lambda: "f1: t=1.0" in c.logs("f1"), 180, "f1 at tick 1", poll=0.5)
    c("kill", "f1", env=env)
    assert c.wait_exited("f1", timeout=60) == 137  # SIGKILL
    c("start", "f1", env=env)
    codes = {name: c.wait_exited(name, timeout=300) for name in PROCESS_USERS}
    world_log = c.logs("world")
    assert codes == dict.fromkeys(PROCESS_USERS, 0), {n: c.logs(n)[-800:] for n in codes}
    mcap = tmp_path / "flt.mcap"
    shutil.copy2(c.volume("recordings") / "flt.mcap", mcap)
    c("down", "-v")
    assert c.leftovers() == {"containers": [], "networks": [], "volumes": []}

    missed = re.search(r"ticks not answered while up: (\{.*\})", world_log)
    assert missed, world_log[-2000:]
    assert set(json.loads(missed.group(1))) == {"f1"}  # only f1, for a while
    log = read_log(str(mcap))
    ticks = [round(t) for t, _ in log.channels["/world/poses"]]
    assert ticks == list(range(61))  # the run went on to its end
    f1 = sorted({round(t) for t, _ in log.channels["/wire/robot/f1/state"]})
    gap = sorted(set(ticks) - set(f1))
    assert gap and gap[0] > 0 and f1[-1] == 60, f1  # answered, then not, then to the end
    summary = load_run(str(mcap)).summary
    assert len(summary.incarnations["f1"]) == 2  # two processes: its counters restarted
    assert len(summary.incarnations["f2"]) == 1


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_sweep_profile_runs_on_a_dask_scheduler_and_two_worker_containers(
    stack: compose_engine.Compose, tmp_path: Path
) -> None:
    """`--profile sweep`: the scheduler and two workers as containers (`up --scale`), the sweep
    as their client (`run sweep ...`, the compose file's own form): its CSVs are the local
    executor's, to the byte."""
    c = stack
    grid = ["paper-triangle", "--set", "duration=20", "--set", "control.k_l=1,2", "--seeds", "1"]
    local = tmp_path / "local"
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "sweep", *grid, "--out", str(local),
         "--jobs", "2"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0 and "sweep: 2/2 runs done" in r.stdout, r.stderr[-2000:]
    t0 = time.monotonic()
    c("--profile", "sweep", "up", "-d", "--scale", "sweep-worker=2", "sweep-worker")
    _wait_health(c, "sweep-worker", count=2)
    out = c("--profile", "sweep", "run", "--rm", "-T", "sweep", "sweep", *grid,
            "--executor", "dask", "--address", "tcp://sweep-scheduler:8786", "--shared-out",
            "--out", "/data/s", timeout=600)  # fmt: skip
    compose_engine.TIMES["compose sweep"] = round(time.monotonic() - t0, 1)
    assert "tcp://sweep-scheduler:8786, 2 worker(s)" in out.stdout, out.stdout[-2000:]
    assert "sweep: 2/2 runs done" in out.stdout
    there = c.volume("recordings") / "s"
    for name in ("sweep.csv", "cells.csv"):
        assert (there / name).read_text() == (local / name).read_text(), name
    assert len(os.listdir(there / "runs")) == 2
    c("--profile", "sweep", "down", "-v")
    assert c.leftovers() == {"containers": [], "networks": [], "volumes": []}
