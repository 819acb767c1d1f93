"""Analysis of run folders: load, replay in MJX and MuJoCo C, the paper's figures and tables.

Public API:
- runs: load_run(folder, checkpoint=) -> Run (cfg, solutions, metrics, state); Solution;
  seed_solutions(cfg); best_table (the four motor programs as infix text). Reading the run
  folder itself (config, checkpoints, JSON lines) is mjxgp.runfolder's: load_config, restore.
- replay: replay_solutions / replay_mjx (one batched MJX call, record=True, per-individual
  feedback switch) -> Replay; replay_reference (MuJoCo C) -> Reference; agreement;
  training_slots (the training's batch layout, for exact replays); with_duration (replay_s).
- figures: displacement_figure (Fig. 3/7), fitness_figure (Fig. 4), trajectory_figure
  (Fig. 5/8/9/10), save.
- plausibility: could a real robot walk it (foot separation, leg-leg contact, servo limits).
- checks: table2, completed, walked_full_path, converse_scenario, improvement_over_seed.
- champion: champion files (one individual, its settings, provenance); from_run, load_any.
- video: frames of recorded qpos (mujoco.Renderer, terrain drawn), MP4 + GIF, GL backends.
- live: stepping one individual in MuJoCo C per control period (the viewer, closed loops).
- codegen: a champion as one self-contained Python or C controller (python -m mjxgp.export).
``python -m mjxgp.report`` puts them together into report.md (imported on use, not here:
video, live and codegen stay out of a plain ``import mjxgp.analysis``).
"""

from mjxgp.analysis import checks, figures, plausibility
from mjxgp.analysis.replay import (
    Reference,
    Replay,
    RunReplay,
    agreement,
    replay_mjx,
    replay_reference,
    replay_run,
    replay_solutions,
    training_slots,
    with_duration,
)
from mjxgp.analysis.runs import Run, Solution, best_table, load_run, seed_solutions
from mjxgp.runfolder import load_config

__all__ = [
    "plausibility",
    "Reference",
    "Replay",
    "Run",
    "RunReplay",
    "Solution",
    "agreement",
    "best_table",
    "checks",
    "figures",
    "load_config",
    "load_run",
    "replay_mjx",
    "replay_reference",
    "replay_run",
    "replay_solutions",
    "seed_solutions",
    "training_slots",
    "with_duration",
]
