"""Evolution loop: the state of all runs and controllers, and one generation as a pure step."""

from mjxgp.evolve.core import (
    Champion,
    EvaluateFn,
    Evaluation,
    EvolutionState,
    Metrics,
    compute_metrics,
    core_config,
    evaluate,
    from_tree,
    init_state,
    initial_key,
    jit_init,
    jit_step,
    run_keys,
    step,
    to_tree,
)

__all__ = [
    "Champion",
    "EvaluateFn",
    "Evaluation",
    "EvolutionState",
    "Metrics",
    "compute_metrics",
    "core_config",
    "evaluate",
    "from_tree",
    "init_state",
    "initial_key",
    "jit_init",
    "jit_step",
    "run_keys",
    "step",
    "to_tree",
]
