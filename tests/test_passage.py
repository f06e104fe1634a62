"""The leader's sensed passage (agents.passage) on synthetic scans: rays cast against boxes and
discs, the paper's two passages (Sec. 4, Fig. 9) on a straight plan."""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass
from itertools import pairwise

import pytest
from formation.agents.core import Pose, Slot
from formation.agents.geometry import path_point
from formation.agents.passage import (
    PassageMemory,
    PassageParams,
    allowed_offset,
    path_points,
    scaled_slots,
    select_offset,
    sense_passage,
)
from formation.agents.trajectory import ArcSegment, LeaderPlan
from hypothesis import assume, given, settings
from hypothesis import strategies as st

LINE = {"f1": Slot(5.0, 5.0)}  # the paper's line formation: the follower abreast, 5 m right
PARAMS = PassageParams(d_min=1.0, d_max=5.0, margin=1.0, radius=0.25, look_ahead=15.0)
BEAMS = 360
RANGE_MAX = 25.0
X0 = 60.0  # [m] where the passage's blocks begin (they end at X0 + 10)


@dataclass(frozen=True)
class FakeScan:
    angle_min: float
    angle_increment: float
    range_max: float
    ranges: tuple[float, ...]


def _ray_box(p, u, box) -> float:
    (x0, y0), (x1, y1) = box
    t_lo, t_hi = 0.0, math.inf
    for pi, ui, lo, hi in ((p[0], u[0], x0, x1), (p[1], u[1], y0, y1)):
        if abs(ui) < 1e-12:
            if not lo <= pi <= hi:
                return math.inf
            continue
        a, b = (lo - pi) / ui, (hi - pi) / ui
        t_lo, t_hi = max(t_lo, min(a, b)), min(t_hi, max(a, b))
    return t_lo if t_lo <= t_hi else math.inf


def _ray_disc(p, u, c, r) -> float:
    dx, dy = p[0] - c[0], p[1] - c[1]
    b = dx * u[0] + dy * u[1]
    disc = b * b - (dx * dx + dy * dy - r * r)
    if disc < 0.0:
        return math.inf
    t = -b - math.sqrt(disc)
    return t if t >= 0.0 else math.inf


def cast(pose: Pose, boxes=(), discs=(), noise=0.0, rng=None, spurious=0) -> FakeScan:
    """A full-turn scan of BEAMS beams from ``pose``: Gaussian range noise [m] and
    ``spurious`` beams that return short at random (dust, a reflection)."""
    inc = 2.0 * math.pi / BEAMS
    out = []
    for i in range(BEAMS):
        a = pose.yaw - math.pi + i * inc
        u = (math.cos(a), math.sin(a))
        r = min(
            [_ray_box((pose.x, pose.y), u, b) for b in boxes]
            + [_ray_disc((pose.x, pose.y), u, c, rad) for c, rad in discs]
            + [math.inf]
        )
        if math.isfinite(r) and noise > 0.0:
            r += rng.gauss(0.0, noise)
        out.append(min(max(r, 0.0), RANGE_MAX))
    for i in rng.sample(range(BEAMS), spurious) if spurious else ():
        out[i] = rng.uniform(0.5, 5.0)
    return FakeScan(-math.pi, inc, RANGE_MAX, tuple(out))


def passage(lo: float, hi: float):
    """The two blocks of a passage whose gap spans y in [lo, hi] (lo < 0 < hi)."""
    return (((X0, hi), (X0 + 10.0, hi + 6.0)), ((X0, lo - 8.0), (X0 + 10.0, lo)))


NARROW = passage(-2.25, 1.25)  # the built-in narrow passage's gap: 3.5 m
WIDE = passage(-6.75, 1.5)  # the built-in wide passage's gap: 8.25 m
PLAN = LeaderPlan.from_schedule(Pose(0.0, 0.0, 0.0), [ArcSegment(200.0, 0.0)])


def drive(boxes, x_end=100.0, step=1.0, params=PARAMS, slots=LINE, **noise):
    """The leader along the straight plan, one scan per metre: [(x, output)]."""
    rng = random.Random(noise.pop("seed", 0))
    mem = PassageMemory.initial(params)
    out = []
    x = 0.0
    while x <= x_end:
        pose = Pose(x, 0.0, 0.0)
        o = sense_passage(cast(pose, boxes, rng=rng, **noise), pose, PLAN, x, slots, params, mem)
        mem = o.memory
        out.append((x, o))
        x += step
    return out


def test_narrow_passage_detected_at_the_look_ahead_distance() -> None:
    run = drive(NARROW)
    first = next(x for x, o in run if o.offset < PARAMS.d_max)
    # the blocks' faces enter the window [s - rear, s + look_ahead] at X0 - look_ahead, and
    # count as obstacles once `confirm` scans (one per metre here) returned from them
    assert X0 - PARAMS.look_ahead <= first <= X0 - PARAMS.look_ahead + PARAMS.confirm - 1
    inside = [o for x, o in run if X0 <= x <= X0 + 10.0]
    assert all(o.offset == pytest.approx(1.0) for o in inside)  # 2.25 - 0.25 - 1 m
    assert all(o.width == pytest.approx(3.5, abs=0.05) for o in inside)
    # the shape reaches 1 m before the leader reaches the passage
    assert next(x for x, o in run if o.offset == pytest.approx(1.0)) < X0 - 5.0


def test_narrow_passage_recovers_after_it_with_the_hold() -> None:
    run = drive(NARROW)
    back = next(x for x, o in run if x > X0 and o.offset == PARAMS.d_max)
    rear = PARAMS.rear
    # the blocks leave the window at X0 + 10 + rear; then the way must stay wide for hold
    assert X0 + 10.0 + rear + PARAMS.hold - 1.0 <= back <= X0 + 10.0 + rear + PARAMS.hold + 1.0
    assert all(o.offset <= 1.0 + 1e-9 for x, o in run if X0 - 5.0 <= x < back)


def test_wide_passage_keeps_the_rigid_shape() -> None:
    run = drive(WIDE)
    assert all(o.offset == PARAMS.d_max and not o.changed for _, o in run)
    inside = [o for x, o in run if X0 <= x <= X0 + 10.0]
    assert all(o.width == pytest.approx(8.25, abs=0.05) for o in inside)
    assert min(o.right for o in inside) == pytest.approx(6.75, abs=0.05)


def test_open_plane_reports_the_scanner_range() -> None:
    run = drive((), x_end=10.0)
    assert all(o.width == RANGE_MAX * 2 and o.offset == PARAMS.d_max for _, o in run)


def _dips_once(offsets: list[float]) -> bool:
    """Non-increasing to its minimum, then non-decreasing: no flapping."""
    i = offsets.index(min(offsets))
    down, up = offsets[: i + 1], offsets[i:]
    return all(a >= b for a, b in pairwise(down)) and all(a <= b for a, b in pairwise(up))


@settings(max_examples=5, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**16), noise=st.floats(0.0, 0.1), spurious=st.integers(0, 2))
def test_noise_does_not_flap_the_shape(seed: int, noise: float, spurious: int) -> None:
    offsets = [o.offset for _, o in drive(NARROW, noise=noise, seed=seed, spurious=spurious)]
    assert _dips_once(offsets)
    assert min(offsets) == pytest.approx(1.0)
    assert offsets[0] == offsets[-1] == PARAMS.d_max
    changes = sum(1 for a, b in pairwise(offsets) if a != b)
    assert changes <= 4  # a few steps down as the passage comes into view, one back up
    wide = [o.offset for _, o in drive(WIDE, noise=noise, seed=seed, spurious=spurious)]
    assert set(wide) == {PARAMS.d_max}


def test_width_at_the_threshold_does_not_flap() -> None:
    """A way that allows D = 4.5 on one tick and 5 on the next: narrowed once, held."""
    mem = PassageMemory.initial(PARAMS)
    offsets = []
    for i in range(40):
        lo = -(4.5 + 1.25 + (0.3 if i % 2 else 0.0))  # right clearance 5.75 / 6.05 m
        boxes = (((-50.0, lo - 5.0), (250.0, lo)),)
        pose = Pose(float(i), 0.0, 0.0)
        o = sense_passage(cast(pose, boxes, rng=random.Random(i)), pose, PLAN, i, LINE, PARAMS, mem)
        mem = o.memory
        offsets.append(o.offset)
    assert offsets[-1] == pytest.approx(4.5)
    assert sum(1 for a, b in pairwise(offsets) if a != b) <= 1


def test_the_follower_is_not_an_obstacle() -> None:
    """The follower abreast (d = 5 m) returns beams; known as a peer it narrows nothing."""
    follower = ((0.0, -5.0), 0.25)
    mem = PassageMemory.initial(PARAMS)
    pose = Pose(0.0, 0.0, 0.0)
    params = PassageParams(**{**_fields(PARAMS), "confirm": 1})
    scan = cast(pose, discs=[follower], rng=random.Random(1))
    seen = sense_passage(scan, pose, PLAN, 0.0, LINE, params, mem, peers=[(0.0, -5.0)])
    assert seen.offset == PARAMS.d_max and seen.right == RANGE_MAX
    blind = sense_passage(scan, pose, PLAN, 0.0, LINE, params, mem)  # without the peer
    assert blind.right == pytest.approx(4.75, abs=0.02) and blind.offset < PARAMS.d_max


def test_a_robot_moving_along_is_no_obstacle_a_standing_one_is() -> None:
    """Unknown as a peer (its state lost or late), a follower abreast that moves with the
    leader returns in each cell for one scan only; a robot standing beside the path, scan
    after scan."""
    mem = PassageMemory.initial(PARAMS)
    for i in range(20):
        pose = Pose(float(i), 0.0, 0.0)
        scan = cast(pose, discs=[((float(i), -4.6), 0.25)], rng=random.Random(i))
        o = sense_passage(scan, pose, PLAN, float(i), LINE, PARAMS, mem)
        mem = o.memory
        assert o.offset == PARAMS.d_max, i
    mem = PassageMemory.initial(PARAMS)
    offsets = []
    for i in range(20):
        pose = Pose(float(i), 0.0, 0.0)
        scan = cast(pose, discs=[((12.0, -4.6), 0.25)], rng=random.Random(i))
        o = sense_passage(scan, pose, PLAN, float(i), LINE, PARAMS, mem)
        mem = o.memory
        offsets.append(o.offset)
    assert min(offsets) == pytest.approx(3.0)  # 4.35 - 1.25 m -> 3 m (steps of 0.5 m)


def _fields(p: PassageParams) -> dict:
    return {f: getattr(p, f) for f in p.__slots__}


@settings(max_examples=50, deadline=None, derandomize=True)
@given(sigma=st.floats(1.0, 59.0), d=st.floats(-4.0, 4.0))
def test_path_points_invert_path_point_on_a_curved_plan(sigma: float, d: float) -> None:
    plan = LeaderPlan.from_schedule(
        Pose(1.0, 2.0, 0.4), [ArcSegment(20.0, 0.0), ArcSegment(20.0, 0.1), ArcSegment(20.0, -0.05)]
    )
    i, s0, start = plan.locate(sigma)
    x, y = path_point(start, plan.segments[i].k, sigma - s0, d)
    [(got_sigma, got_d)] = path_points(plan, [(x, y)], 0.0, 60.0) or [(None, None)]
    assert got_sigma == pytest.approx(sigma, abs=1e-6)
    assert got_d == pytest.approx(d, abs=1e-6)


def test_shape_is_scaled_and_bounded_on_both_sides() -> None:
    wedge = {"a": Slot(2.0, 4.0), "b": Slot(-4.0, 6.0)}
    scaled = scaled_slots(wedge, 2.0)
    assert scaled == {"a": Slot(1.0, 2.0), "b": Slot(-2.0, 3.0)}
    p = PassageParams(d_min=1.0, d_max=4.0, margin=0.5, radius=0.5)
    # the left follower binds: (3.0 - 1.0) / 4 * 4 = 2 m; the right alone would allow 4 m
    assert allowed_offset(wedge, left=3.0, right=10.0, params=p) == pytest.approx(2.0)
    assert allowed_offset(wedge, left=10.0, right=2.0, params=p) == pytest.approx(2.0)
    assert select_offset(2.2, PassageParams(d_min=1.0, d_max=4.0, step=0.5)) == 2.0
    assert select_offset(0.3, PassageParams(d_min=1.0, d_max=4.0)) == 1.0
    assert select_offset(9.0, PassageParams(d_min=1.0, d_max=4.0)) == 4.0


# -- on the wire: the leader's PassageMsg, believed only from the leader's own key ------------


def test_the_recorder_takes_the_sensed_width_only_from_the_leader() -> None:
    from formation.protocol import bundle, keys, messages
    from formation.world.recorder import Derive
    from formation.world.scenario import load_scenario

    from tests.test_hostile import Kept, tick

    sc = load_scenario("narrow-passage")
    w = Kept()
    d = Derive(w, sc, "p")
    d.on(keys.clock("p"), tick(sc, 0))

    def passage(src: str, width: float = 3.5) -> bytes:
        return messages.PassageMsg(src, 0, 0.0, width, 1.25, width - 1.25, 1.0).encode()

    d.on(keys.output("p", "f1"), bundle.pack([passage("f1"), passage("leader")]))
    assert d.rejected.as_dict() == {"kind": 2}  # a follower may send no width, its own or not
    nan = messages.seal(
        b'{"v":1,"kind":"passage","src":"leader","k":0,"t":0.0,"width":NaN,"left":1.0,'
        b'"right":1.0,"offset":1.0}'
    )
    d.on(keys.output("p", "leader"), bundle.pack([nan]))
    assert d.invalid == 1
    assert w.on("/agents/leader/passage") == [] and w.on("/wire/leader/passage") == []
    d.on(keys.output("p", "leader"), bundle.pack([passage("leader")]))
    [got] = w.on("/agents/leader/passage")
    assert messages.PassageMsg.decode(got).width == 3.5
    with pytest.raises(messages.EncodeError):
        messages.PassageMsg("leader", 0, 0.0, -1.0, 0.0, 0.0, 1.0).encode()


# --- Feasible shapes (issue 28 item 3, agents.shapes) ---------------------------------------

from formation.agents.shapes import (  # noqa: E402
    closest_pair,
    column_slots,
    feasible,
    infeasible_pair,
)

D_S, MARGIN = 1.2, 0.3
offsets = st.floats(0.0, 6.0)
spacings = st.floats(0.5, 10.0)
curvs = st.floats(-0.08, 0.08)


def _straight(slot: Slot) -> tuple[float, float]:
    """The slot on a straight, written out (Sec. 2: l_q the chord, d_q right)."""
    return (-math.sqrt(max(slot.l_q**2 - slot.d_q**2, 0.0)), -slot.d_q)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(a=offsets, b=offsets, x=spacings)
def test_two_slots_abreast_are_feasible_iff_their_offsets_differ_by_d_s_plus_margin(
    a: float, b: float, x: float
) -> None:
    assume(abs(abs(a + b) - (D_S + MARGIN)) > 1e-6)  # not on the boundary
    # both x behind the leader (level), a right and b left: a + b apart
    shape = {"f1": Slot(a, math.hypot(x, a)), "f2": Slot(-b, math.hypot(x, b))}
    assert feasible(shape, D_S, MARGIN) == (a + b >= D_S + MARGIN)
    assert closest_pair(shape).distance == pytest.approx(a + b, abs=1e-9)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    ds=st.lists(st.tuples(st.floats(-5.0, 5.0), spacings), min_size=2, max_size=5),
    f=st.floats(0.1, 3.0),
)
def test_the_closest_pair_on_a_straight_is_the_written_geometrys_and_scales(ds, f) -> None:
    assume(all(l_q >= abs(d) for d, l_q in ds))
    shape = {f"f{i}": Slot(d, l_q) for i, (d, l_q) in enumerate(ds)}
    pts = [_straight(s) for s in shape.values()]
    brute = min(math.dist(p, q) for i, p in enumerate(pts) for q in pts[i + 1 :])
    assert closest_pair(shape).distance == pytest.approx(brute, abs=1e-9)
    scaled = {k: Slot(s.d_q * f, s.l_q * f) for k, s in shape.items()}
    assert closest_pair(scaled).distance == pytest.approx(f * brute, abs=1e-9)
    bad = infeasible_pair(shape, D_S, MARGIN)
    assert (bad is None) == (brute >= D_S + MARGIN - 1e-9)
    if bad is not None:
        assert bad.describe().startswith(f"slots {bad.a} and {bad.b}")


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    ds=st.lists(st.tuples(st.floats(-4.0, 4.0), spacings), min_size=2, max_size=4),
    k=curvs,
)
def test_a_mirrored_shape_on_the_mirrored_arc_is_as_feasible(ds, k: float) -> None:
    assume(all(l_q >= abs(d) for d, l_q in ds))
    shape = {f"f{i}": Slot(d, l_q) for i, (d, l_q) in enumerate(ds)}
    mirror = {f: Slot(-s.d_q, s.l_q) for f, s in shape.items()}
    a, b = closest_pair(shape, [k]), closest_pair(mirror, [-k])
    assert a.distance == pytest.approx(b.distance, abs=1e-6)
    # checking on more curvatures only ever finds a closer pair
    assert closest_pair(shape, [0.0, k]).distance <= min(
        closest_pair(shape, [0.0]).distance, a.distance
    )


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    ds=st.lists(st.tuples(st.floats(-4.0, 4.0), spacings), min_size=1, max_size=5),
    centre=st.floats(-3.0, 3.0),
    k=st.floats(-0.03, 0.03),
)
def test_a_column_keeps_its_pitch_on_a_straight_and_d_s_on_a_gentle_arc(ds, centre, k) -> None:
    assume(all(l_q >= abs(d) for d, l_q in ds))
    shape = {f"f{i}": Slot(d, l_q) for i, (d, l_q) in enumerate(ds)}
    pitch = D_S + MARGIN + 1.0
    col = column_slots(shape, centre, pitch)
    assert set(col) == set(shape)
    assert all(s.d_q == centre for s in col.values())
    behind = sorted(-_straight(s)[0] for s in col.values())
    assert behind[0] >= pitch - 1e-9  # the first one keeps the pitch from the leader too
    assert all(b - a == pytest.approx(pitch, abs=1e-6) for a, b in pairwise(behind))
    # the front one stays where the front-most slot was, if that is at least a pitch back
    assert behind[0] == pytest.approx(max(min(-_straight(s)[0] for s in shape.values()), pitch))
    assert feasible(col, D_S, MARGIN, [0.0, k])


SCHEDULED = """
name = "sched"
duration = 30.0
[[robots]]
id = "leader"
role = "leader"
start = { x = 0.0, y = 0.0, yaw = 0.0 }
[[robots]]
id = "f1"
role = "follower"
start = { x = -3.5, y = -2.0, yaw = 0.0 }
[[robots]]
id = "f2"
role = "follower"
start = { x = -3.5, y = 2.0, yaw = 0.0 }
[[path.schedule]]
length = 20.0
k = 0.0
[[path.schedule]]
length = 20.0
k = K
[formation.followers]
f1 = { d_q = 2.0, l_q = 4.0 }
f2 = { d_q = -2.0, l_q = 4.0 }
[[formation.changes]]
t = 5.0
followers = { f1 = { d_q = 1.0, l_q = 4.0 } }
[[formation.changes]]
t = 10.0
followers = CHANGE
"""


@pytest.mark.parametrize(
    ("change", "k", "bad"),
    [
        ("{ f2 = { d_q = -0.25, l_q = 4.0 } }", "0.0", "on a straight"),  # 1.25 m apart
        ("{ f2 = { d_q = 1.0, l_q = 5.0 } }", "0.0", "on a straight"),  # 1.03 m, one behind
        # 2.19 m apart on a straight, one behind the other 2 m right; on the arc of radius
        # 2.86 m turning right, their curve (radius 0.86 m) cannot hold the chords (eq 20)
        (
            "{ f1 = { d_q = 2.0, l_q = 4.0 }, f2 = { d_q = 2.0, l_q = 6.0 } }",
            "-0.35",
            "on an arc of k = -0.35",
        ),
    ],
)
def test_an_infeasible_scheduled_change_is_refused_at_load_naming_it_and_the_pair(
    tmp_path, change: str, k: str, bad: str
) -> None:
    import subprocess
    import sys

    from formation.world.scenario import ScenarioError, load_scenario

    good = tmp_path / "good.toml"
    good.write_text(
        SCHEDULED.replace("CHANGE", "{ f2 = { d_q = -1.0, l_q = 4.0 } }").replace("K", k)
    )
    load_scenario(str(good))  # 2 m apart: feasible
    path = tmp_path / "bad.toml"
    path.write_text(SCHEDULED.replace("CHANGE", change).replace("K", k))
    with pytest.raises(ScenarioError, match=r"formation\.changes\[1\].*slots f1 and f2") as e:
        load_scenario(str(path))
    assert bad in str(e.value)
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "formation.changes[1]" in r.stderr and "f1 and f2" in r.stderr


# --- The column where the followers cannot pass abreast (issue 28 item 3) -------------------

TRIANGLE = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}
ECHELON_RIGHT = {"f1": Slot(2.0, 4.0), "f2": Slot(4.0, 8.0)}
ECHELON_LEFT = {f: Slot(-s.d_q, s.l_q) for f, s in ECHELON_RIGHT.items()}
WEDGE4 = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0), "f3": Slot(4.0, 8.0), "f4": Slot(-4.0, 8.0)}


def _params_for(slots) -> PassageParams:
    from formation.agents.passage import outer_offset, rear_extent

    p = PassageParams(d_min=0.5, d_max=outer_offset(slots), margin=1.0, look_ahead=15.0)
    return dataclasses.replace(p, rear=rear_extent(slots, p))


def _along(slot: Slot) -> float:
    return math.sqrt(slot.l_q**2 - slot.d_q**2)


@pytest.mark.parametrize(
    ("slots", "gap", "centre"),
    [
        # gap y in [lo, hi] (d = -y); keep = radius 0.25 + margin 1 = 1.25 m from each side
        (TRIANGLE, (-1.5, 1.5), 0.0),  # 3 m centred (the case)
        (TRIANGLE, (-1.0, 1.0), 0.0),  # 2 m: narrower than 2 keep: the gap's middle
        (TRIANGLE, (-2.5, 0.5), 0.75),  # 3 m off-centre to the right (d > 0): keep - left
        (TRIANGLE, (-0.5, 2.5), -0.75),  # ... to the left
        (ECHELON_RIGHT, (-1.5, 1.5), 0.0),  # both followers right of the leader
        (ECHELON_LEFT, (-2.5, 0.5), 0.75),  # both left, the gap off to the right
        (WEDGE4, (-1.5, 1.5), 0.0),  # 4 followers
        (WEDGE4, (-0.5, 2.5), -0.75),
    ],
    ids=[
        "tri-3m",
        "tri-2m",
        "tri-off-right",
        "tri-off-left",
        "ech-right",
        "ech-left-off",
        "wedge4",
        "wedge4-off-left",
    ],
)
def test_a_gap_too_narrow_abreast_makes_a_column_on_it_and_back(slots, gap, centre) -> None:
    from formation.agents.shapes import slot_order

    params = _params_for(slots)
    run = drive(passage(*gap), x_end=110.0, params=params, slots=slots)
    shapes = [o.slots for _, o in run]
    for x, o in run:  # every shape held keeps d_s + margin between every pair of slots
        assert feasible(o.slots, D_S, MARGIN), (x, o.slots)
        assert o.changed == bool(o.reason)
    changes = [(x, o) for x, o in run if o.changed]
    cols = [(x, o) for x, o in changes if o.memory.column is not None]
    assert cols and "cannot hold the followers abreast" in cols[0][1].reason
    assert cols[0][0] <= X0 - 10.0  # announced well before the gap
    # first staggered: each follower already a pitch behind the one before, at its own d_q ...
    x_stag, stag = cols[0]
    behind = [_along(stag.slots[f]) for f in slot_order(slots, centre)]
    assert all(stag.slots[f].d_q == slots[f].d_q for f in slots)
    assert all(b - a == pytest.approx(2.5, abs=1e-6) for a, b in pairwise(behind))
    # ... then merged onto the line, `stagger` of the leader's travel later, before the gap
    x_col, last = cols[-1]
    assert "merged" in next(o.reason for x, o in cols if o.memory.merged)
    assert next(x for x, o in cols if o.memory.merged) == pytest.approx(x_stag + 3.0)
    assert x_col <= X0 - 5.0
    col = last.slots
    (d,) = {s.d_q for s in col.values()}  # all on one line ...
    assert d == pytest.approx(centre, abs=0.05)  # ... the gap's
    # one behind the other in slot order, d_s + margin + COLUMN_GAP = 2.5 m apart
    behind = [_along(col[f]) for f in slot_order(slots, centre)]
    assert behind[0] >= 2.5 - 1e-6
    assert all(b - a == pytest.approx(2.5, abs=1e-6) for a, b in pairwise(behind))
    # held through the gap (its 10 m, and the column's rear) and then the written shape again
    back = changes[-1]
    assert back[1].memory.column is None and "abreast again" in back[1].reason
    assert back[0] >= X0 + 10.0 + behind[-1]
    assert shapes[-1] == {f: Slot(s.d_q, s.l_q) for f, s in slots.items()}
    assert all(o.memory.column is not None for x, o in run if X0 - 5.0 <= x <= X0 + 10.0)


@pytest.mark.parametrize("slots", [TRIANGLE, WEDGE4, LINE, {"f1": Slot(-5.0, 5.0)}])
def test_a_gap_that_holds_the_followers_abreast_only_scales_the_shape(slots) -> None:
    """6 m centred: the triangle scales to D = 1.5 m (3 m between its followers); a single
    follower, right or left, has no pair: scaled as ever, never a column."""
    params = _params_for(slots)
    gap = (-3.0, 3.0) if slots is not LINE else (-2.25, 1.25)
    run = drive(passage(*gap), x_end=110.0, params=params, slots=slots)
    assert all(o.memory.column is None for _, o in run)
    assert min(o.offset for _, o in run) < params.d_max  # it did narrow
    assert all(feasible(o.slots, D_S, MARGIN) for _, o in run)
    assert run[-1][1].slots == slots
