"""The example law beside the paper's, under the same faults: examples/my_law/compare.png.

    python examples/my_law/compare.py [--out PNG] [--duration S] [--loss P] [--latency S]

Two real runs of paper-triangle through formation.api, the same seed and faults (default 10 %
loss and 0.3 s latency on every link), one with the paper's law on both followers and one with
SlotTracking (law.py beside this file, imported by the robots from PYTHONPATH). The figure:
e(F) over time with the band e_2, and the followers' paths beside the leader's.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import formation.api as fa

HERE = Path(__file__).resolve().parent
LAWS = {"paper (OTR/SDR)": "paper", "SlotTracking (Kanayama 1990)": "law:SlotTracking"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(HERE / "compare.png"), help="the PNG to write")
    p.add_argument("--duration", type=float, help="simulated seconds (default the scenario's)")
    p.add_argument("--loss", type=float, default=0.1, help="loss probability on every link")
    p.add_argument("--latency", type=float, default=0.3, help="latency on every link [s]")
    p.add_argument("--seed", type=int, default=1)
    ns = p.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with tempfile.TemporaryDirectory(prefix="compare-") as tmp:
        draw(ns, Path(tmp), plt)


def draw(ns: argparse.Namespace, tmp: Path, plt) -> None:
    faults = {"loss": ns.loss, "latency": ns.latency}
    runs = {}
    for i, (label, law) in enumerate(LAWS.items()):
        runs[label] = fa.run(
            "paper-triangle",
            seed=ns.seed,
            duration=ns.duration,
            faults=faults,
            set={"robots.f1.law": law, "robots.f2.law": law},
            env={"PYTHONPATH": str(HERE)},
            out=tmp / f"run-{i}",
        )
        s = runs[label].summary
        print(
            f"{label}: final e(F) {s['final_e_F']:.3f} m, in band at {s['time_to_converge']} s, "
            f"min spacing {s['min_spacing']:.2f} m, {s['messages']['dropped']} messages dropped"
        )

    fig, (ax_e, ax_xy) = plt.subplots(1, 2, figsize=(12, 4.8))
    band = None
    for (label, r), colour in zip(runs.items(), ("tab:blue", "tab:orange"), strict=True):
        df = r.frames()
        band = r.summary["band"]
        e = df.groupby("t").e_F.first()
        ax_e.plot(e.index, e.values, color=colour, label=label)
        for rid, style in (("f1", "-"), ("f2", "--")):
            f = df[df.robot == rid]
            ax_xy.plot(f.x, f.y, style, color=colour, lw=1.2, label=f"{rid}, {label}")
        lead = df[df.robot == "leader"]
    ax_xy.plot(lead.x, lead.y, color="black", lw=1.0, label="leader")
    if band is not None:
        ax_e.axhline(band, color="grey", ls=":", label=f"band e_2 = {band:g} m")
    ax_e.set_yscale("symlog", linthresh=0.1)
    ax_e.set_ylim(0.0, None)
    ax_e.set_xlabel("t [s]")
    ax_e.set_ylabel("e(F) [m]")
    ax_e.set_title(f"paper-triangle, loss {ns.loss:g}, latency {ns.latency:g} s, seed {ns.seed}")
    ax_e.legend(fontsize=8)
    ax_xy.set_aspect("equal")
    ax_xy.set_xlabel("x [m]")
    ax_xy.set_ylabel("y [m]")
    ax_xy.set_title("paths")
    ax_xy.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(ns.out, dpi=110)
    print(f"wrote {ns.out}")


if __name__ == "__main__":
    main()
