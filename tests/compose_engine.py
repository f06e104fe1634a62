"""A real container engine for the compose test (tests/test_compose.py): podman as root.

What it takes, all from Debian (``python3 dev.py test`` installs it as root with apt-get):

- ``podman`` (4.3), run with a ``containers.conf`` of ours (``CONTAINERS_CONF``) that sets
  ``default_ulimits = []``: the sandbox forbids raising rlimits, and runc fails otherwise
  ("error setting rlimit type 7");
- a base image made without any image registry: ``debootstrap --variant=minbase`` of bookworm
  with Python 3.11 and its venv module, imported with ``podman import``; cached in podman's own
  storage under a tag that is a hash of its recipe, so that a second run reuses it;
- the project's wheels, built on this machine with ``pip wheel`` (it reaches the registries;
  a container does not), cached under /var/cache keyed by pyproject.toml and the Python
  version, copied into the build context's docker/wheels: the image's pip installs them with
  ``--no-index``;
- ``podman system service`` (Docker's API on a unix socket), driven by Debian's
  ``docker-compose`` (1.29) on the compose file as written.

Podman runs healthchecks from systemd timers, and there is no systemd here (PID 1 is not
init): :class:`HealthDriver` runs ``podman healthcheck run`` for every container of the
project at its own healthcheck's interval, as Docker's daemon would. That is the one part
the engine does not do by itself; the checks, their results and compose's gate on them
(``depends_on: condition: service_healthy``) are the engine's and compose's own.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CACHE = Path(os.environ.get("FORMATION_COMPOSE_CACHE", "/var/cache/formation-compose"))
SUITE, MIRROR = "bookworm", "http://deb.debian.org/debian"
BASE_PACKAGES = ("python3", "python3-venv", "python3-pip")
BASE_REPO = "localhost/formation-base"
CONTAINERS_CONF = "[containers]\ndefault_ulimits = []\n"
# what the image's build context holds (docker/Dockerfile's COPY lines, .dockerignore)
CONTEXT = ("pyproject.toml", "README.md", ".dockerignore", "agents", "protocol", "world",
           "formation", "docker")  # fmt: skip
TIMES: dict[str, float] = {}  # [s wall] what each step took in this session (printed at the end)


def why_not() -> str | None:
    """Why the engine cannot run on this machine, or None."""
    if sys.platform != "linux":
        return "the compose test needs Linux (podman as root)"
    if os.geteuid() != 0:
        return "the compose test needs root (rootful podman, debootstrap); run as root"
    missing = [c for c in ("podman", "docker-compose", "debootstrap") if not shutil.which(c)]
    if missing:
        return (
            f"{', '.join(missing)} not installed (Debian packages; `python3 dev.py test` "
            "installs them as root with apt-get)"
        )
    return None


def run(cmd: list[str], timeout: float = 120, check: bool = True, **kw):
    kw.setdefault("stdin", subprocess.DEVNULL)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False, **kw)
    if check and out.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {out.returncode}:\n{out.stdout}\n{out.stderr}")
    return out


@contextmanager
def _locked(name: str):
    """One builder at a time of a cached thing (two test sessions on the machine)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / f"{name}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _timed(name: str, t0: float) -> None:
    TIMES[name] = round(time.monotonic() - t0, 1)


def _ping(sock: Path) -> bool:
    """Docker's ``GET /_ping`` on the service's socket."""
    try:
        with socket.socket(socket.AF_UNIX) as s:
            s.settimeout(5)
            s.connect(str(sock))
            s.sendall(b"GET /_ping HTTP/1.0\r\nHost: d\r\n\r\n")
            return b"OK" in s.recv(4096)
    except OSError:
        return False


class Podman:
    """podman with our containers.conf, and its Docker API service on a socket of ours."""

    def __init__(self, work: Path) -> None:
        CACHE.mkdir(parents=True, exist_ok=True)
        self.conf = CACHE / "containers.conf"
        self.conf.write_text(CONTAINERS_CONF)
        self.env = {**os.environ, "CONTAINERS_CONF": str(self.conf)}
        self.sock = work / "podman.sock"
        self.service: subprocess.Popen | None = None
        self.log = work / "podman-service.log"

    def __call__(self, *args: str, timeout: float = 120, check: bool = True):
        return run(["podman", *args], timeout=timeout, check=check, env=self.env)

    def start_service(self) -> None:
        with open(self.log, "wb") as fh:
            self.service = subprocess.Popen(
                ["podman", "system", "service", "--time=0", f"unix://{self.sock}"],
                env=self.env, stdout=fh, stderr=subprocess.STDOUT,
            )  # fmt: skip
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.service.poll() is not None:
                raise AssertionError(f"podman system service exited: {self.log.read_text()}")
            if self.sock.exists() and _ping(self.sock):
                return
            time.sleep(0.2)  # polling the socket's appearance, with a deadline
        raise AssertionError("podman system service did not answer within 60 s")

    def stop_service(self) -> None:
        if self.service is not None and self.service.poll() is None:
            self.service.terminate()
            try:
                self.service.wait(30)
            except subprocess.TimeoutExpired:
                self.service.kill()
                self.service.wait(10)

    def image_exists(self, ref: str) -> bool:
        return self("image", "exists", ref, check=False).returncode == 0

    def base_image(self) -> str:
        """The Debian base (debootstrap, imported), cached under a tag hashing its recipe."""
        recipe = json.dumps([SUITE, MIRROR, "minbase", BASE_PACKAGES,
                             run(["debootstrap", "--version"]).stdout.strip()])  # fmt: skip
        ref = f"{BASE_REPO}:{hashlib.sha256(recipe.encode()).hexdigest()[:16]}"
        with _locked("base"):
            if self.image_exists(ref):
                TIMES["debootstrap"] = 0.0  # cached
                return ref
            t0 = time.monotonic()
            with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
                root = Path(tmp) / "root"
                run(["debootstrap", "--variant=minbase", f"--include={','.join(BASE_PACKAGES)}",
                     SUITE, str(root), MIRROR], timeout=1200)  # fmt: skip
                _timed("debootstrap", t0)
                t1 = time.monotonic()
                tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
                imp = subprocess.run(["podman", "import", "-", ref], stdin=tar.stdout,
                                     capture_output=True, env=self.env, timeout=600)  # fmt: skip
                assert tar.stdout is not None
                tar.stdout.close()
                assert tar.wait() == 0 and imp.returncode == 0, imp.stderr
                _timed("podman import", t1)
        return ref


def wheels() -> Path:
    """The project's dependencies (the `dask` extra too) and its build back-end as wheels,
    built here once per pyproject.toml and Python version (pip's own cache makes it quick)."""
    what = (REPO / "pyproject.toml").read_bytes() + sys.version.encode()
    key = hashlib.sha256(what).hexdigest()[:16]
    out = CACHE / f"wheels-{key}"
    with _locked("wheels"):
        if (out / ".complete").exists():
            TIMES["wheels"] = 0.0
            return out
        t0 = time.monotonic()
        shutil.rmtree(out, ignore_errors=True)
        run([sys.executable, "-m", "pip", "wheel", "-q", "--wheel-dir", str(out),
             f"{REPO}[dask]", "setuptools>=68", "wheel"], timeout=1200)  # fmt: skip
        for own in out.glob("formation_zenoh-*.whl"):  # the image builds the package itself
            own.unlink()
        (out / ".complete").write_text("")
        _timed("wheels", t0)
    return out


def build_context(dest: Path) -> Path:
    """A copy of what the image is built from, with the wheels in docker/wheels; the compose
    file is then dest/docker/compose.yaml, as written (its ./secrets land in the copy)."""
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info", "secrets", ".env", "*.whl")
    dest.mkdir(parents=True)
    for name in CONTEXT:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=skip)
        else:
            shutil.copy2(src, dest / name)
    for whl in wheels().glob("*.whl"):
        shutil.copy2(whl, dest / "docker" / "wheels" / whl.name)
    return dest / "docker" / "compose.yaml"


def context_digest(ctx: Path, base: str) -> str:
    """A hash of everything an image is built from: the context's files and the base image."""
    h = hashlib.sha256(base.encode())
    for f in sorted(p for p in ctx.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(ctx)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


class HealthDriver(threading.Thread):
    """``podman healthcheck run`` for every running container of a compose project, each at
    its healthcheck's interval (Docker's daemon does this; podman leaves it to systemd)."""

    def __init__(self, podman: Podman, project: str) -> None:
        super().__init__(daemon=True)
        self.podman, self.project = podman, project
        self.halt = threading.Event()
        self.due: dict[str, float] = {}
        # (wall time, service, exit code, container id) of every check run
        self.results: list[tuple[float, str, int, str]] = []

    def _containers(self) -> list[dict]:
        out = self.podman("ps", "--format", "json", "--filter",
                          f"label=com.docker.compose.project={self.project}",
                          check=False, timeout=30)  # fmt: skip
        try:
            return json.loads(out.stdout or "[]")
        except ValueError:
            return []

    def run(self) -> None:
        while not self.halt.is_set():
            now = time.monotonic()
            for c in self._containers():
                cid = c["Id"]
                if cid not in self.due:
                    info = self.podman("inspect", cid, "--format",
                                       "{{json .Config.Healthcheck}}", check=False)  # fmt: skip
                    hc = json.loads(info.stdout or "null") if info.returncode == 0 else None
                    if not hc or not hc.get("Test") or hc["Test"][0] == "NONE":
                        self.due[cid] = float("inf")
                        continue
                    self.due[f"{cid}/interval"] = hc.get("Interval", 30e9) / 1e9
                    self.due[cid] = now + self.due[f"{cid}/interval"]
                if now >= self.due[cid]:
                    r = self.podman("healthcheck", "run", cid, check=False, timeout=60)
                    name = c.get("Labels", {}).get("com.docker.compose.service", cid[:12])
                    self.results.append((time.time(), name, r.returncode, cid))
                    self.due[cid] = time.monotonic() + self.due[f"{cid}/interval"]
            self.halt.wait(0.5)

    def stop(self) -> None:
        self.halt.set()
        self.join(60)


class Compose:
    """Debian's docker-compose on one compose file and project, against podman's Docker API."""

    def __init__(self, podman: Podman, file: Path, project: str, base: str) -> None:
        self.podman, self.file, self.project = podman, file, project
        self.health: HealthDriver | None = None  # the healthchecks' driver, while one runs
        clean = {k: v for k, v in os.environ.items() if not k.startswith(("FORMATION_", "DOCKER_"))}
        self.env = {**clean, "DOCKER_HOST": f"unix://{podman.sock}", "FORMATION_BASE_IMAGE": base}

    def __call__(self, *args: str, env: dict[str, str] | None = None, timeout: float = 300,
                 check: bool = True):  # fmt: skip
        cmd = ["docker-compose", "--ansi", "never", "-p", self.project, "-f", str(self.file), *args]
        return run(cmd, timeout=timeout, check=check, env={**self.env, **(env or {})},
                   cwd=self.file.parent)  # fmt: skip

    def containers(self) -> dict[str, dict]:
        """Every container of the project (running or not), by service: podman's inspect."""
        label = f"label=com.docker.compose.project={self.project}"
        ids = self.podman("ps", "-a", "-q", "--filter", label).stdout.split()
        if not ids:
            return {}
        info = json.loads(self.podman("inspect", *ids).stdout)
        return {c["Config"]["Labels"]["com.docker.compose.service"]: c for c in info}

    def leftovers(self) -> dict[str, list[str]]:
        """What of the project is still on the engine: containers, networks, volumes."""
        label = f"label=com.docker.compose.project={self.project}"
        return {
            "containers": self.podman("ps", "-a", "-q", "--filter", label).stdout.split(),
            "networks": self.podman("network", "ls", "-q", "--filter", label).stdout.split(),
            "volumes": self.podman("volume", "ls", "-q", "--filter", label).stdout.split(),
        }

    def volume(self, name: str) -> Path:
        """Where a named volume of the project is on this machine (rootful podman)."""
        out = self.podman("volume", "inspect", f"{self.project}_{name}", "--format",
                          "{{.Mountpoint}}")  # fmt: skip
        return Path(out.stdout.strip())

    def wait_exited(self, service: str, timeout: float) -> int:
        """The exit code of a service's container, once it has exited."""
        cid = self.containers()[service]["Id"]
        out = self.podman("wait", cid, timeout=timeout)
        return int(out.stdout.strip().splitlines()[-1])

    def logs(self, service: str) -> str:
        cid = self.containers()[service]["Id"]
        out = self.podman("logs", cid, check=False)
        return out.stdout + out.stderr
