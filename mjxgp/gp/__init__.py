"""GP engine: postfix token programs, a vmappable interpreter and jittable variation operators.

See mjxgp/gp/README.md for the representation, protected operators and operator choices.
"""

from .init import init_population, ramped_half_and_half
from .interpreter import (
    Lowered,
    evaluate,
    evaluate_batch,
    evaluate_lowered,
    lower,
    protected_div,
    protected_exp,
    sigmoid,
)
from .operators import (
    VariationStats,
    clean_fitness,
    crossover,
    next_generation,
    next_generation_jit,
    next_generation_with_stats,
    point_mutation,
    subtree_mutation,
    tournament_select,
)
from .parse import parse, parse_individual, parse_population, to_infix, validate
from .tokens import (
    ARITY,
    ERC,
    INPUT_NAMES,
    N_OPS,
    OP_NAMES,
    PAD,
    PROGRAM_NAMES,
    SENSOR_OPS,
    TERMINALS_CLOSED_LOOP,
    TERMINALS_OPEN_LOOP,
    GPConfig,
    Programs,
    concat_programs,
    empty_programs,
    stack_programs,
)
from .tree import TreeInfo, is_valid, random_tree, random_tree_from_bits, tree_bits, tree_info

# short names for the pieces of next_generation
select = tournament_select
mutate = subtree_mutation

__all__ = [
    "ARITY",
    "ERC",
    "INPUT_NAMES",
    "N_OPS",
    "OP_NAMES",
    "PAD",
    "PROGRAM_NAMES",
    "SENSOR_OPS",
    "TERMINALS_CLOSED_LOOP",
    "TERMINALS_OPEN_LOOP",
    "GPConfig",
    "Lowered",
    "Programs",
    "TreeInfo",
    "VariationStats",
    "clean_fitness",
    "concat_programs",
    "crossover",
    "empty_programs",
    "evaluate",
    "evaluate_batch",
    "evaluate_lowered",
    "init_population",
    "is_valid",
    "lower",
    "mutate",
    "next_generation",
    "next_generation_jit",
    "next_generation_with_stats",
    "parse",
    "parse_individual",
    "parse_population",
    "point_mutation",
    "protected_div",
    "protected_exp",
    "ramped_half_and_half",
    "random_tree",
    "random_tree_from_bits",
    "select",
    "sigmoid",
    "stack_programs",
    "subtree_mutation",
    "to_infix",
    "tournament_select",
    "tree_bits",
    "tree_info",
    "validate",
]
