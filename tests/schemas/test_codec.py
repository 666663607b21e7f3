"""The one codec of the schemas' documents: fields and types from the dataclass, both ways."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import pytest

from schemas.codec import decoding, from_data, read_document, to_data


@dataclass(frozen=True)
class Leaf:
    step: str
    seconds: float = 0.0

    JSON_NAMES: ClassVar[dict[str, str]] = {"step": "stage"}


@dataclass
class Document:
    name: str
    count: int
    leaves: tuple[Leaf, ...] = ()
    pinned: list[Leaf] = field(default_factory=list)
    by_uri: dict[str, Leaf] = field(default_factory=dict)
    parent: int | None = None
    pair: tuple[float, float] = (0.0, 1.0)
    extra: dict[str, Any] = field(default_factory=dict)


class BadDocument(ValueError):
    pass


def test_a_document_goes_out_and_comes_back_with_its_types():
    document = Document("d", 2, (Leaf("label", 1.5),), [Leaf("report")], {"s3://x": Leaf("train-gen")}, 4, (2.0, 3.0),
                        {"note": [1, 2]})
    data = to_data(document)
    assert data["leaves"] == [{"stage": "label", "seconds": 1.5}] and data["pair"] == [2.0, 3.0]
    assert from_data(Document, data) == document
    assert from_data(Document, {"name": "n", "count": "3"}) == Document("n", 3)  # defaults, and int("3")


def test_missing_and_mistyped_fields_are_named_with_the_file():
    with pytest.raises(BadDocument, match=r"d\.json: missing field 'count'"), decoding("d.json", BadDocument):
        from_data(Document, {"name": "n"})
    with pytest.raises(BadDocument, match=r"d\.json: .*expected a list"), decoding("d.json", BadDocument):
        from_data(Document, {"name": "n", "count": 1, "leaves": 3})
    with pytest.raises(BadDocument, match="missing field 'stage'"), decoding("d.json", BadDocument):
        from_data(Document, {"name": "n", "count": 1, "leaves": [{"step": "x"}]})  # the file's key, not the field's


@pytest.mark.parametrize("text, message", [("{", "d.json: not JSON"), ("[]", "expected an object at the top level"),
                                            ("{}", "missing field 'format'"),
                                            ('{"format": "2.0"}', "d.json: doc format 2.0, this code reads 1.3 (redo)")])
def test_the_envelope_refuses_what_it_cannot_read(text, message):
    with pytest.raises(BadDocument, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_document(text, "d.json", BadDocument, version_key="format", expected="1.3", what="doc format",
                      advice=" (redo)")
    assert read_document('{"format": "1.0", "a": 1}', "d.json", BadDocument, version_key="format", expected="1.3",
                         what="doc format") == {"format": "1.0", "a": 1}
