"""The container deployment (docker/): the compose file validates and holds what it must.

There is no Docker engine here: ``docker-compose config`` (Debian's docker-compose package)
validates and resolves the file; the resolved file is read as data with the YAML library that
docker-compose itself runs on (its own interpreter), so that this project needs no YAML
dependency. The services' processes are exercised as processes by the security and namespace
tests.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from formation import deploy
from tests.test_router import RouterProcess, free_port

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
    assert re.search(r"^FROM python:3\.11-slim", text, re.MULTILINE)
    users = re.findall(r"^USER (\S+)", text, re.MULTILINE)
    assert users and users[-1] not in ("root", "0")
    assert "pip install ." in text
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
