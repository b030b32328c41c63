"""Reading an LLM's answer: JSON extraction, schema validation, checks against the request.

:func:`parse_answer` turns raw text into a validated answer or raises :class:`AnswerError` whose
message is fed back to the model in the repair round. :func:`strict_json_schema` gives the
schema in the form OpenAI's strict structured outputs accept.
"""

from __future__ import annotations

import copy
import json
import re
from typing import Any, TypeVar

from pydantic import ValidationError

from shared.errors import DefaultCodedError, ErrorCode
from shared.messages import WireModel
from shared.wire.reasoner import (
    LocaliseAnswer,
    LocaliseRequest,
    MatchAnswer,
    MatchRequest,
    TaskAnswer,
    TaskRequest,
)

A = TypeVar("A", bound=WireModel)
_FENCE = re.compile(r"^```(?:json)?\s*(.*?)\s*```$", re.DOTALL)
#: Keywords strict structured outputs may refuse; the answer is re-validated here anyway.
_UNSUPPORTED_KEYWORDS = ("title", "default", "description", "minLength", "maxLength", "minimum", "maximum",
                         "maxItems", "minItems", "exclusiveMinimum", "exclusiveMaximum")


class AnswerError(DefaultCodedError, ValueError):
    """The answer is unusable; the message says why (it is shown to the model)."""

    default_code = ErrorCode.LLM_BAD_ANSWER


def extract_json(text: str) -> Any:
    """The JSON value in ``text``: bare, in a code fence, or the outermost ``{...}`` in prose."""
    stripped = text.strip()
    fenced = _FENCE.match(stripped)
    if fenced:
        stripped = fenced.group(1)
    try:
        return json.loads(stripped)
    except json.JSONDecodeError as exc:
        first, last = stripped.find("{"), stripped.rfind("}")
        if 0 <= first < last:
            try:
                return json.loads(stripped[first:last + 1])
            except json.JSONDecodeError:
                pass
        raise AnswerError(f"the answer is not valid JSON ({exc.msg} at char {exc.pos})") from None


def check_task(answer: TaskAnswer, request: TaskRequest) -> None:
    both = set(answer.human_parts) & set(answer.free_parts)
    if both:
        raise AnswerError(f"parts {sorted(both)} are listed as held and as free")
    if request.known_part_names:
        for field, parts in (("human_parts", answer.human_parts), ("free_parts", answer.free_parts)):
            bad = [p for p in parts if p not in request.known_part_names]
            if bad:
                raise AnswerError(f"{field} {bad} are not parts of a {request.object_name}; its parts are "
                                  f"{request.known_part_names}")
    if answer.human_parts and not answer.how_task_is_done.strip():
        raise AnswerError("how_task_is_done is empty")


def check_localise(answer: LocaliseAnswer, request: LocaliseRequest) -> None:
    wanted = sorted(r.index for r in request.regions)
    got = sorted(lab.region_index for lab in answer.labels)
    if got != wanted:
        raise AnswerError(f"labels must name each region exactly once: region indices {wanted}, got {got}")
    if request.known_part_names:
        allowed = {*request.known_part_names, "unknown"}
        bad = sorted({lab.part for lab in answer.labels} - allowed)
        if bad:
            raise AnswerError(f"parts {bad} are not among the given part names {sorted(allowed)}")


def check_match(answer: MatchAnswer, request: MatchRequest) -> None:
    if answer.exemplar_id is None:
        if answer.part_mapping or answer.alignment_parts:
            raise AnswerError("exemplar_id is null but a part mapping is given")
        return
    exemplar = next((e for e in request.exemplars if e.id == answer.exemplar_id), None)
    if exemplar is None:
        raise AnswerError(f"exemplar_id {answer.exemplar_id!r} is not one of {[e.id for e in request.exemplars]}")
    for pair in answer.part_mapping:
        if request.query_parts and pair.query_part not in request.query_parts:
            raise AnswerError(f"query part {pair.query_part!r} is not one of {request.query_parts}")
        if pair.exemplar_part not in exemplar.part_names:
            raise AnswerError(f"exemplar part {pair.exemplar_part!r} is not one of {exemplar.part_names}")
    if len(answer.alignment_parts) != 2:
        raise AnswerError("alignment_parts must hold exactly two pairs")
    if any(p not in answer.part_mapping for p in answer.alignment_parts):
        raise AnswerError("alignment_parts must be entries of part_mapping")
    a, b = answer.alignment_parts
    if a.exemplar_part == b.exemplar_part or a.query_part == b.query_part:
        raise AnswerError("the two alignment pairs must use different parts")
    bad = sorted(set(answer.human_parts_on_exemplar) - set(exemplar.part_names))
    if bad:
        raise AnswerError(f"human_parts_on_exemplar {bad} are not parts of {exemplar.id}")


CHECKS = {"task": check_task, "localise": check_localise, "match": check_match}


def parse_answer(text: str, model: type[A], method: str, request: WireModel) -> A:
    """Validate ``text`` as ``model`` and check it against ``request``; raises :class:`AnswerError`."""
    data = extract_json(text)
    try:
        answer = model.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'answer'}: {e['msg']}" for e in exc.errors()[:5])
        raise AnswerError(f"the answer does not match the schema: {problems}") from None
    CHECKS[method](answer, request)
    return answer


def strict_json_schema(model: type[WireModel]) -> dict[str, Any]:
    """``model``'s JSON schema with every property required, no extra properties and no
    keywords strict structured outputs refuse."""

    def visit(node: Any) -> Any:
        if isinstance(node, dict):
            node = {k: visit(v) for k, v in node.items() if k not in _UNSUPPORTED_KEYWORDS
                    or (k in ("title", "description") and isinstance(v, dict))}
            if node.get("type") == "object" and "properties" in node:
                node["additionalProperties"] = False
                node["required"] = list(node["properties"])
            return node
        if isinstance(node, list):
            return [visit(v) for v in node]
        return node

    return visit(copy.deepcopy(model.model_json_schema()))
