"""Which candidates a round draws, and how they are cut into shards.

The candidates of one (object, scale) in a round are the sequence 0, 1, 2, …
and they are drawn in *blocks*: block ``k`` covers indices ``[kB, (k+1)B)``,
``B`` being the generator's ``block_size``, and is drawn from the seed
``derive_seed(round seed, object_id, scale key, first index)``. A draw never
depends on how the round is cut into shards, on the other objects in the
round or on the executor, so the i-th candidate of an (object, scale) is the
same pose wherever it is computed.

A round can grow: asking for more candidates than were drawn adds draws that
start where the drawn ones end (a partly drawn block is continued by a draw
of its own, seeded by its own first index, then whole blocks follow); asking
for new objects or scales adds their draws. What was drawn is recorded in the
round manifest, so a later run draws, simulates and writes only what is new.

A *part* of a round is the set of draws one run added; its draws are cut into
shards contiguously by candidate count, in (object_id, scale, first) order,
a draw never split, so a shard holds few objects.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass

from ugg.conventions import scale_key
from ugg.errors import BadInput


@dataclass(frozen=True)
class ObjectScale:
    """One (object, scale) of a round request with the number of candidates it should have."""

    object_id: str
    object_name: str
    scale: float
    candidates: int


@dataclass(frozen=True)
class WorkItem:
    """One draw: candidates ``first .. first + count - 1`` of one (object, scale), drawn together from ``seed``."""

    object_id: str
    object_name: str
    scale: float
    first: int
    count: int
    seed: int

    @property
    def key(self) -> tuple[str, float]:
        return (self.object_id, scale_key(self.scale))

    @property
    def end(self) -> int:
        return self.first + self.count


def derive_seed(*parts: object) -> int:
    """A 63-bit seed from any hashable description; stable across machines."""
    text = "\x1f".join(repr(p) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def draw_seed(round_seed: int, object_id: str, scale: float, first: int) -> int:
    """The seed of the draw that starts at candidate ``first`` of (object, scale)."""
    return derive_seed(round_seed, object_id, scale_key(scale), first)


def new_draws(
    requested: Iterable[ObjectScale], drawn: dict[tuple[str, float], int], block_size: int, round_seed: int
) -> list[WorkItem]:
    """The draws that take each requested (object, scale) from its ``drawn`` count to its requested count.

    ``drawn`` maps ``(object_id, scale_key)`` to the candidates already drawn
    (0 when absent). Fewer requested than drawn adds nothing: a round never
    shrinks. Sorted by (object_id, scale, first).
    """
    if block_size < 1:
        raise BadInput(f"block size must be at least 1, got {block_size}")
    items = []
    for pair in requested:
        start = drawn.get((pair.object_id, scale_key(pair.scale)), 0)
        first = start
        while first < pair.candidates:
            end = min(pair.candidates, (first // block_size + 1) * block_size)
            items.append(
                WorkItem(pair.object_id, pair.object_name, scale_key(pair.scale), first, end - first,
                         draw_seed(round_seed, pair.object_id, pair.scale, first))
            )
            first = end
    return sorted(items, key=lambda i: (i.object_id, i.scale, i.first))


def assign_shards(items: list[WorkItem], shards: int, *, keep_pairs_together: bool = False) -> list[list[WorkItem]]:
    """Cut ``items`` (in their order) into at most ``shards`` contiguous, non-empty shards of near-equal size.

    A draw is never split; each unit (a draw, or with ``keep_pairs_together``
    all draws of one (object, scale), so a scorer can rank them together) goes
    to the shard its middle candidate falls in, so the cut depends only on the items.
    """
    if shards < 1:
        raise BadInput(f"--shards must be at least 1, got {shards}")
    units: list[list[WorkItem]] = []
    for item in items:
        if keep_pairs_together and units and units[-1][-1].key == item.key:
            units[-1].append(item)
        else:
            units.append([item])
    total = sum(item.count for item in items)
    if not total:
        return []
    plan: list[list[WorkItem]] = [[] for _ in range(min(shards, len(units)))]
    count = len(plan)
    before = 0
    for unit in units:
        size = sum(item.count for item in unit)
        index = min(count - 1, (2 * before + size) * count // (2 * total))
        plan[index].extend(unit)
        before += size
    return [items_ for items_ in plan if items_]


def grasp_id(object_id: str, scale: float, generator_key: str, round_index: int, seed: int, index: int) -> str:
    """DESIGN §3: a hash of (object_id, scale, generator, round, seed, index); one id names one pose.

    ``generator_key`` is the generator's identity digest (id, params and
    checkpoint), not only its id, so two generators with the same id but other
    params never share ids; ``seed`` is the seed of the draw the candidate came from.
    """
    text = f"{object_id}|{scale_key(scale)}|{generator_key}|{round_index}|{seed}|{index}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]
