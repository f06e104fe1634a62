"""``formation paper``: the paper's Sec. 4 experiments through the real system, claim by claim.

``plan`` (which runs, their scenario files, running them) -> ``measure`` (one run's log) ->
``claims`` (each claim judged) -> ``report`` (tables, JSON, figures); ``command`` is the CLI.
Imports ``formation.review``, ``world`` and ``agents``.
"""

from formation.paper.claims import NOT_RUN, build_claims, build_form_claims, first_hold
from formation.paper.command import main, parser
from formation.paper.measure import (
    Measured,
    check_run,
    first_regulation,
    handovers,
    leader_arrival,
    mode_switches,
    passage_span,
    settling_time,
    window_mean,
)
from formation.paper.plan import (
    AGREES,
    BY_CONSTRUCTION,
    CONSTANT_GAINS,
    DEFAULT_FORM,
    DIFFERS,
    FORMS,
    LAWS,
    NARROW,
    NOT_MEASURED,
    QUICK_DURATION,
    REPORTED,
    TRIANGLE,
    WIDE,
    Experiment,
    VariantError,
    builtin_text,
    experiments,
    form_name,
    set_table,
    variant_text,
    write_variants,
)

__all__ = [
    "AGREES",
    "BY_CONSTRUCTION",
    "CONSTANT_GAINS",
    "DEFAULT_FORM",
    "DIFFERS",
    "FORMS",
    "LAWS",
    "NARROW",
    "NOT_MEASURED",
    "NOT_RUN",
    "QUICK_DURATION",
    "REPORTED",
    "TRIANGLE",
    "WIDE",
    "Experiment",
    "Measured",
    "VariantError",
    "build_claims",
    "build_form_claims",
    "builtin_text",
    "check_run",
    "experiments",
    "first_hold",
    "first_regulation",
    "form_name",
    "handovers",
    "leader_arrival",
    "main",
    "mode_switches",
    "parser",
    "passage_span",
    "set_table",
    "settling_time",
    "variant_text",
    "window_mean",
    "write_variants",
]
