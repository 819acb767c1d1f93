"""The robot and its simulation: model, terrains, CPG controller, batched MJX rollout, fitness.

Public API:
- Scenario, SCENARIOS: what an evaluation asks (stages, durations, penalties).
- SimConfig, CPGConfig: simulation and controller settings.
- make_evaluator(scenario, sim, feedback=, record=, rhs=) -> Evaluator, the jitted population
  evaluation; Evaluator.on(scenario) reuses its compile for a scenario of the same shape.
- EvalResult, Trajectory: what it returns.
- gait: the hand-tuned seed gait (gait_rhs, variants, seed_texts).
- reference.simulate_stage: the same controller in MuJoCo C, the reference simulator.
"""

from mjxgp.sim import gait
from mjxgp.sim.cpg import CPGConfig
from mjxgp.sim.physics import SimConfig
from mjxgp.sim.rollout import EvalResult, Evaluator, Trajectory, gp_rhs, make_evaluator
from mjxgp.sim.scenario import SCENARIOS, Scenario
from mjxgp.sim.terrain import TERRAINS

__all__ = [
    "CPGConfig",
    "EvalResult",
    "Evaluator",
    "SCENARIOS",
    "Scenario",
    "SimConfig",
    "TERRAINS",
    "Trajectory",
    "gait",
    "gp_rhs",
    "make_evaluator",
]
