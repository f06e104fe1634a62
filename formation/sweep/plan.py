"""What a sweep runs: its axes, their cells and each cell's scenario, all checked up front.

An axis is a scenario field (``--set control.k_l=1,2,3``, any path of the scenario model, with
items of ``robots``/``obstacles`` by index or id and the followers' slots by id) or one of the
fault shorthands of ``formation run`` (``--latency``, ``--jitter``, ``--loss``, ``--burst``: a
link fault on every agent link; ``faults.latency`` and the others name them in ``--set`` too).
A cell is one point of the axes (their cartesian product, or ``--zip``: paired) and one seed.
Every point's scenario is built and validated by the scenario model before any run starts, so
a typo costs one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import re
import tomllib
from dataclasses import dataclass
from typing import Any

from formation.overrides import CliError, load_with_overrides

# The fault shorthands of `formation run` (formation.overrides): sweep flag -> run's namespace.
SHORTHANDS = ("latency", "jitter", "loss", "burst")


@dataclass(frozen=True, slots=True)
class Axis:
    """One swept quantity: a scenario field path or a fault shorthand, and its values."""

    name: str  # "control.k_l", or a shorthand ("latency", ...), or "compensation"
    texts: tuple[str, ...]  # the values as the user wrote them (CSV columns, labels)
    values: tuple[Any, ...]  # the parsed values (TOML literals; shorthands: floats or text)

    @property
    def shorthand(self) -> bool:
        return self.name in SHORTHANDS or self.name == "compensation"


@dataclass(frozen=True, slots=True)
class Cell:
    """One run of the sweep: a point of the axes and a seed."""

    point: int  # index of the point in the plan (same for every seed)
    params: tuple[tuple[str, str], ...]  # (axis name, value text) per axis, in axis order
    seed: int

    def name(self) -> str:
        """The run's directory name: stable for the same plan (``--resume`` keys on it)."""
        parts = [f"{_short(k)}{_safe(v)}" for k, v in self.params]
        body = "_".join(parts)[:80]
        return (
            f"p{self.point:03d}_{body}_s{self.seed}" if body else f"p{self.point:03d}_s{self.seed}"
        )


def _short(name: str) -> str:
    return name.rsplit(".", 1)[-1].replace("_", "")


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "-", text)


# -- values -----------------------------------------------------------------------------------
def split_values(text: str) -> list[str]:
    """``"1,2,[3,4]"`` -> ``["1", "2", "[3,4]"]``: commas outside brackets and quotes."""
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_value(text: str) -> Any:
    """A TOML literal (``2``, ``0.5``, ``true``, ``[1, 2]``, ``"x"``); anything else: the text."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_set(spec: str) -> Axis:
    """``--set PATH=V1,V2,...`` -> an Axis (raises CliError naming the flag)."""
    path, sep, values = spec.partition("=")
    path = path.strip()
    if not sep or not path or not values.strip():
        raise CliError(f"--set {spec!r}: expected FIELD=V1,V2,... (e.g. control.k_l=1,2,3)")
    texts = split_values(values)
    if any(not t for t in texts):
        raise CliError(f"--set {spec!r}: an empty value")
    if path == "seed":  # every run's seed comes from --seeds
        raise CliError("--set seed: the seeds are an axis of their own (--seeds N)")
    alias = path.removeprefix("faults.")
    if alias in SHORTHANDS and path in (alias, f"faults.{alias}"):
        return shorthand_axis(alias, texts)
    if len(set(texts)) != len(texts):
        raise CliError(f"--set {path}: a value appears twice ({', '.join(texts)})")
    return Axis(path, tuple(texts), tuple(parse_value(t) for t in texts))


def shorthand_axis(name: str, texts: list[str]) -> Axis:
    """A fault shorthand's values, checked like ``formation run`` checks its flag."""
    values: list[Any] = []
    for t in texts:
        if name == "burst":
            values.append(t)  # "" (none) or P_GB,P_BG: checked with the scenario
            continue
        try:
            v = float(t)
        except ValueError:
            what = "a probability in [0, 1]" if name == "loss" else "a time in seconds >= 0"
            raise CliError(f"--{name}: expected {what}, got {t!r}") from None
        values.append(v)
    if len(set(texts)) != len(texts):
        raise CliError(f"--{name}: a value appears twice ({', '.join(texts)})")
    return Axis(name, tuple(texts), tuple(values))


# -- a scenario field by path -----------------------------------------------------------------
def _raw(obj: Any) -> Any:
    """One level of a scenario value as plain data the loader takes back."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, tuple):
        return list(obj)
    if isinstance(obj, dict):
        return dict(obj)
    if obj is None:
        return {}
    return obj


def _item(seq: list, key: str, where: str) -> int:
    """Index of ``key`` in a list of scenario items: a number, or an item's ``id``."""
    if key.isdigit() and int(key) < len(seq):
        return int(key)
    for i, x in enumerate(seq):
        if getattr(x, "id", None) == key:
            return i
    ids = [str(x.id) for x in seq if getattr(x, "id", None) is not None]
    known = f"ids {', '.join(ids)} or " if ids else ""
    raise CliError(f"--set {where}: no item {key!r} (expected {known}an index 0..{len(seq) - 1})")


def set_field(sc, path: str, value: Any):
    """Scenario ``sc`` with the field at dotted ``path`` set to ``value``, re-validated."""
    from formation.world.scenario import ScenarioError, with_overrides

    keys = path.split(".")
    top = keys[0]
    if len(keys) == 1:
        new = value
    else:
        new = _raw(getattr(sc, top, None))
        cur = new
        for i, k in enumerate(keys[1:], start=1):
            last = i == len(keys) - 1
            if isinstance(cur, list):
                k = _item(cur, k, ".".join(keys[: i + 1]))
                idx: Any = int(k)
            elif isinstance(cur, dict):
                idx = k
            else:
                raise CliError(f"--set {path}: {'.'.join(keys[:i])} is a value, not a table")
            if last:
                cur[idx] = value
            else:
                child = _raw(cur[idx]) if (isinstance(cur, list) or idx in cur) else {}
                cur[idx] = child
                cur = child
    try:
        return with_overrides(sc, **{top: new})
    except ScenarioError as e:
        raise CliError(f"--set {path}: {e}") from None
    except TypeError as e:  # a value the loader cannot type (e.g. a table where a number goes)
        raise CliError(f"--set {path}: {e}") from None


# -- the plan ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Point:
    """One combination of axis values and its validated scenario."""

    index: int
    params: tuple[tuple[str, str], ...]
    scenario: Any  # world.scenario.Scenario


def _ns(duration: float | None, assignment: dict[str, Any]) -> argparse.Namespace:
    """The namespace ``load_with_overrides`` takes, from a point's shorthand values."""
    comp = assignment.get("compensation")
    burst = assignment.get("burst") or None
    return argparse.Namespace(
        seed=None,
        duration=duration,
        latency=assignment.get("latency"),
        jitter=assignment.get("jitter"),
        loss=assignment.get("loss"),
        burst=burst,
        partition=[],
        corrupt=None,
        kill=[],
        freeze=[],
        no_compensation=comp is False,
    )


def points(scenario: str, axes: list[Axis], zipped: bool, duration: float | None) -> list[Point]:
    """Every point of the axes with its scenario, validated (CliError: one line)."""
    swept = [a for a in axes if a.name != "compensation"]
    comp = [a for a in axes if a.name == "compensation"]
    if zipped and swept:
        lengths = {a.name: len(a.values) for a in swept}
        if len(set(lengths.values())) > 1:
            shown = ", ".join(f"{k} {n}" for k, n in lengths.items())
            raise CliError(f"--zip: the axes need as many values each ({shown})")
        combos = [tuple(a.values[i] for a in swept) for i in range(len(swept[0].values))]
        texts = [tuple(a.texts[i] for a in swept) for i in range(len(swept[0].values))]
    else:
        combos = list(itertools.product(*(a.values for a in swept)))
        texts = list(itertools.product(*(a.texts for a in swept)))
    out: list[Point] = []
    cache: dict[tuple, Any] = {}
    comp_vals = list(zip(comp[0].values, comp[0].texts, strict=True)) if comp else [(None, None)]
    for combo, text in zip(combos, texts, strict=True):
        for cval, ctext in comp_vals:
            assignment = {a.name: v for a, v in zip(swept, combo, strict=True) if a.shorthand}
            if cval is not None:
                assignment["compensation"] = cval
            key = tuple(sorted(assignment.items(), key=lambda kv: kv[0]))
            if key not in cache:
                cache[key] = load_with_overrides(scenario, _ns(duration, assignment))
            sc = cache[key]
            for a, v in zip(swept, combo, strict=True):
                if not a.shorthand:
                    sc = set_field(sc, a.name, v)
            params = tuple(zip((a.name for a in swept), text, strict=True))
            if ctext is not None:
                params += (("compensation", ctext),)
            out.append(Point(len(out), params, sc))
    return out


def cells(pts: list[Point], seeds: list[int]) -> list[Cell]:
    return [Cell(p.index, p.params, s) for p in pts for s in seeds]
