"""The shape of the parts of a sweep record's `result` that reports compute with, and the walker that checks one.

`RESULT` describes what the report modules (sweep_data, report_tables, report_plots, router_report,
annotator_report, headroom, readouts) read from a result: each value's kind, where it is present. A damaged or
hand-edited record whose parts are of other kinds is refused by `sweep.record_problem` with one line naming the
file, instead of crashing a report with a traceback. A reader module that starts reading a new field of a result
adds it here.

A key of an `Obj` may be null where the readers treat null as absent (`.get(k) is not None`, `.get(k) or {}`); it
is named in `not_null` where they compute with the value itself, and in `required` where they index it
(`e["step"]`). Elements of a list and values of an `Each` are never null: the readers compute with every one.
Parts no report reads (timings, settings, a pool's sizes) are not described, and a record may hold more keys than
described here.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any


def is_number(value: Any) -> bool:
    """A number a report can compute with: not a bool, and not an integer too large for a float (nan and inf are
    floats)."""
    return isinstance(value, float) or is_integer(value)


def is_integer(value: Any) -> bool:
    """An integer a report can compute with: not a bool, and within float range (matplotlib and numpy take it)."""
    return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= sys.float_info.max


def shown(value: Any) -> str:
    """A value in an error message: its JSON kind, with short scalars shown as they are."""
    if isinstance(value, dict | list):
        return f"a JSON {'object' if isinstance(value, dict) else 'array'}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


@dataclass(frozen=True)
class Scalar:
    """A value `test` accepts, named `one` (`a number`), or `many` in a list (`numbers`)."""

    one: str
    many: str
    test: Callable[[Any], bool]


@dataclass(frozen=True)
class Obj:
    """An object whose named keys have the given kinds, each checked where present."""

    keys: Mapping[str, Kind]
    not_null: tuple[str, ...] = ()
    """Keys that may be absent but not null."""
    required: tuple[str, ...] = ()
    """Keys that must be present and not null."""


@dataclass(frozen=True)
class Each:
    """An object whose every value has one kind; its keys match `key_pattern` (`key_words` says how)."""

    value: Kind
    key_pattern: str = ".*"
    key_words: str = ""


@dataclass(frozen=True)
class ListOf:
    """A list whose every element has one kind (and `length` elements, where given)."""

    item: Kind
    length: int | None = None


Kind = Scalar | Obj | Each | ListOf


def words(kind: Kind, many: bool = False) -> str:
    """What `kind` is, in an error message: `a list of numbers` (`lists of numbers` with `many`)."""
    match kind:
        case Scalar():
            return kind.many if many else kind.one
        case Obj():
            return "objects" if many else "an object"
        case Each():
            return ("objects of " if many else "an object of ") + words(kind.value, many=True)
        case ListOf():
            size = "" if kind.length is None else f"{kind.length} "
            return ("lists of " if many else "a list of ") + size + words(kind.item, many=True)


NUMBER = Scalar("a number", "numbers", is_number)
INTEGER = Scalar("an integer", "integers", is_integer)

DIAGNOSTICS = ("context_spread", "gate_entropy", "mean_gate_entropy", "expert_correlation", "expert_spread")
"""The router diagnostics a routing block records (`training.router_diagnostics`) and the router report tabulates."""
NULL_TEST = Obj({"null_p95": NUMBER})
"""A permutation null of an AMI (`training.routing`): its 95th percentile."""
ROUTING = Obj({
    **dict.fromkeys(("mutual_information", "entropy", "ami_type", "ami_annotator", "ami_corrupted"), NUMBER),
    **dict.fromkeys(DIAGNOSTICS, NUMBER),
    "ami_type_null": NULL_TEST, "ami_annotator_null": NULL_TEST,
    "utilization": ListOf(NUMBER),
    "experts": INTEGER,
    "load_by_type": Each(ListOf(NUMBER)),
    "gradient_norms": Obj({"router_to_experts": NUMBER}),
}, not_null=("experts",))
"""A PrefMoE-family reward model's routing (report_tables, report_plots, router_report)."""
ANNOTATORS = Obj({
    **dict.fromkeys(("population_accuracy", "confident_share", "ami_type", "ami_type_ceiling"), NUMBER),
    "ami_type_null": NULL_TEST,
    "rewards": Each(Obj({"gt_accuracy": NUMBER}), key_pattern=r"expert-[0-9]{1,9}|(?!expert-).*",
                    key_words="expert-<index>"),
    "annotators": ListOf(Obj({"type": INTEGER, "expert": INTEGER}, not_null=("type",))),
    "population": ListOf(NUMBER),
    "type_groups": ListOf(INTEGER),
}, not_null=("rewards",))
"""An annotator-aware reward model's memberships and relabeling rewards (annotator_report)."""
RESULT = Obj({
    "eval": Obj({"score": NUMBER, "episodes": INTEGER, "ci95": ListOf(NUMBER, length=2),
                 "evaluations": ListOf(Obj({"step": INTEGER, "score": NUMBER}, required=("step", "score")))}),
    "reward": Obj({**dict.fromkeys(("val_accuracy", "gt_accuracy", "bayes_ceiling", "return_spearman"), NUMBER),
                   "routing": ROUTING, "annotators": ANNOTATORS}),
    "relabel": Obj(dict.fromkeys(("spearman_step", "spearman_segment", "spearman_return"), NUMBER)),
    "dataset": Obj(dict.fromkeys(("success_rate", "normalized_score_mean"), NUMBER)),
})
"""A record's result, as the reports read it."""


def result_problem(result: dict[str, Any]) -> str | None:
    """Why a record's result is not of the shape `RESULT` describes (`its result's reward.routing.utilization is a
    JSON object, not a list of numbers`), or None."""
    problem = value_problem(RESULT, result, "")
    return None if problem is None else f"its result's {problem}"


def value_problem(kind: Kind, value: Any, where: str) -> str | None:
    """Why `value`, at the dotted path `where`, is not of `kind` (`where is <value>, not <kind>`), or None. A null is
    of every kind: the object or list that holds it decides whether it may be null."""
    if value is None:
        return None
    problem = _own_problem(kind, value, where)
    if problem is not None:
        return problem
    for at, part, child, nullable in _parts(kind, value, where):
        problem = (f"{at} is None, not {words(part)}" if child is None and not nullable
                   else value_problem(part, child, at))
        if problem is not None:
            return problem
    return None


_HOLDER: dict[type, type] = {ListOf: list, Each: dict, Obj: dict}
"""The JSON type of a value of each kind of container."""


def _own_problem(kind: Kind, value: Any, where: str) -> str | None:
    """What is wrong with `value` itself, before its parts: its type, a list's length or numbers (a bad number is the
    list's problem), an object's keys."""
    wrong = f"{where} is {shown(value)}, not {words(kind)}"
    if not isinstance(value, _HOLDER.get(type(kind), object)):
        return wrong
    match kind:
        case Scalar():
            return None if kind.test(value) else wrong
        case ListOf():
            item = kind.item
            numbers = not isinstance(item, Scalar) or all(v is not None and item.test(v) for v in value)
            return None if numbers and kind.length in (None, len(value)) else wrong
        case Each():
            key = next((k for k in value if not re.fullmatch(kind.key_pattern, k, re.DOTALL)), None)
            return None if key is None else f"{where} has the key {shown(key)}, not {kind.key_words}"
        case Obj():
            missing = next((k for k in kind.required if k not in value), None)
            return None if missing is None else f"{where} has no {missing}"


def _parts(kind: Kind, value: Any, where: str) -> Iterator[tuple[str, Kind, Any, bool]]:
    """(path, kind, value, whether it may be null) of each part of a list or object `_own_problem` passed."""
    match kind:
        case ListOf():
            for i, item in enumerate(value):
                yield f"{where}[{i}]", kind.item, item, False
        case Each():
            for key, item in value.items():
                yield f"{where}.{key}", kind.value, item, False
        case Obj():
            nullable = [k for k in kind.keys if k not in (*kind.not_null, *kind.required)]
            for key, part in kind.keys.items():
                if key in value:
                    yield f"{where}.{key}" if where else key, part, value[key], key in nullable
