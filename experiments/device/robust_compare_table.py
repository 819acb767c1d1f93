"""The table of issue 12's comparison, from its folder: one run folder per name (the paper's
single evaluation, sim.robust.k=...) and each one's transfer_<name>.json from
`python -m mjxgp.bench parts=[transfer]`.

    python experiments/device/robust_compare_table.py runs/robust_issue12_flat paper k8 \
        [--figure runs/robust_issue12_flat/comparison.png]

robust_compare_issue12.sh prints it last; it needs no GPU and reads only small files.
``--figure PATH`` also draws it (`mjxgp.analysis.figures.transfer_comparison_figure`) once
every named run has its transfer."""

from __future__ import annotations

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from mjxgp.bench import transfer_figures
from mjxgp.runfolder import read_jsonl, read_summary


def generation_seconds(run: Path) -> dict[str, list[float]]:
    """Each generation's seconds in the run's metrics.jsonl, by the device it ran on."""
    by_card: dict[str, list[float]] = defaultdict(list)
    for m in read_jsonl(run / "metrics.jsonl"):  # [] if missing
        by_card[m["device"]].append(m["seconds"])
    return by_card


def best_generations(run: Path) -> list[int]:
    """The generation of each controller-1 line of the run's best.jsonl, in order: the
    individuals the transfer read (population_from=<run>/best.jsonl)."""
    return [b["generation"] for b in read_jsonl(run / "best.jsonl") if b["controller"] == 1]


def seconds_per_generation(run: Path) -> str:
    """'<median> s/gen on <device> (<n> gens)' for each device the run's generations ran on."""
    by_card = generation_seconds(run)
    return (
        ", ".join(
            f"{statistics.median(s):.2f} s/gen on {card} ({len(s)} gens)"
            for card, s in by_card.items()
        )
        or "no generation yet"
    )


def transfer_lines(run: Path, transfer: dict, summary: dict) -> list[str]:
    """The generation bests' walk rate, forward and lateral figures, then the champion's."""
    lines = []
    for kind in ("perturbed", "unperturbed"):
        worlds = f"{transfer['worlds']} held-out" if kind == "perturbed" else "1 unperturbed"
        lines.append(
            f"    generation bests ({transfer['individuals']}, {transfer['distinct']} distinct)"
            f" x {worlds}: {transfer_figures(transfer[kind])}"
        )
    gens = best_generations(run)
    per = transfer["per_individual"]
    for champ in summary.get("best", []):  # the champion is its generation's best
        if champ["controller"] != 1 or champ["generation"] not in gens:
            continue
        i = gens.index(champ["generation"])
        lines.append(
            f"    champion (generation {champ['generation']}, fitness {champ['fitness']:.3f}): "
            f"walk {100 * per['walk_rate'][i]:.0f} % of held-out, median forward "
            f"{per['median_forward_m'][i]:.3f} m; unperturbed forward "
            f"{per['forward_m'][i][0]:.3f} m, "
            f"{'walks' if per['unperturbed_walked'][i] else 'falls'}"
        )
    return lines


def table(folder: Path, names: list[str]) -> list[str]:
    """The comparison's lines for the runs `names` under `folder`."""
    lines = [
        f"{folder.name}: 'walk' = share of (individual, world) with no fall and no v_nan in "
        "MuJoCo C at the accurate reference; held-out = the transfer worlds, 1 = unperturbed"
    ]
    for name in names:
        run = folder / name
        if not run.is_dir():
            raise SystemExit(f"{run}: no such run folder")
        summary = read_summary(run) or {}
        lines.append(
            f"--- {name}: {summary.get('generations', 0)} generations"
            f"{'' if summary.get('finished') else ' (not finished)'}; "
            f"{seconds_per_generation(run)}"
        )
        tf = folder / f"transfer_{name}.json"
        if tf.exists():
            lines += transfer_lines(run, json.loads(tf.read_text())["transfer"], summary)
        else:
            lines.append("    transfer: not run yet")
    return lines


def figure(folder: Path, names: list[str]) -> Any:
    """The comparison's figure: each run's generation bests in the held-out worlds, and its
    median seconds per generation (the card named in the title)."""
    from mjxgp.analysis.figures import transfer_comparison_figure

    runs, cards = [], set()
    for name in names:
        tf = folder / f"transfer_{name}.json"
        if not tf.exists():
            raise SystemExit(f"{tf}: no transfer yet, so no figure")
        per = json.loads(tf.read_text())["transfer"]["per_individual"]
        gens = best_generations(folder / name)[: len(per["walk_rate"])]
        by_card = generation_seconds(folder / name)
        cards |= set(by_card)
        seconds = [x for xs in by_card.values() for x in xs]
        runs.append((name, gens, per, statistics.median(seconds)))
    where = ", ".join(sorted(cards))
    return transfer_comparison_figure(
        runs, f"{folder.name}: generation bests in MuJoCo C at the accurate reference ({where})"
    )


if __name__ == "__main__":
    args = sys.argv[1:]
    out = None
    if "--figure" in args:
        at = args.index("--figure")
        if at + 1 >= len(args):
            raise SystemExit("--figure needs a PATH")
        out = Path(args[at + 1])
        del args[at : at + 2]
    if len(args) < 2:
        raise SystemExit(__doc__)
    print("\n".join(table(Path(args[0]), args[1:])))
    if out is not None:
        from mjxgp.analysis.figures import save

        save(figure(Path(args[0]), args[1:]), out)
        print(f"figure: {out}")
