"""The round plan: block-aligned, seeded draws that do not depend on how a round is cut or grown."""

from hypothesis import given, settings
from hypothesis import strategies as st

from workers.plan import ObjectScale, assign_shards, draw_seed, grasp_id, new_draws

pairs_strategy = st.lists(
    st.builds(
        ObjectScale,
        object_id=st.text("0123456789abcdef", min_size=4, max_size=4),
        object_name=st.just("o"),
        scale=st.sampled_from([0.06, 0.08, 0.1]),
        candidates=st.integers(0, 70),
    ),
    max_size=12,
    unique_by=lambda p: (p.object_id, p.scale),
)


def _candidates(items):
    """(object, scale, index) -> (seed, position in its draw) of every candidate the draws hold."""
    return {(i.object_id, i.scale, i.first + k): (i.seed, i.first) for i in items for k in range(i.count)}


@settings(max_examples=200, deadline=None)
@given(pairs_strategy, st.integers(1, 40), st.integers(0, 2**31))
def test_draws_cover_every_candidate_once_in_blocks(pairs, block, seed):
    items = new_draws(pairs, {}, block, seed)
    covered = sorted((i.object_id, i.scale, i.first + k) for i in items for k in range(i.count))
    assert covered == sorted((p.object_id, p.scale, k) for p in pairs for k in range(p.candidates))
    for item in items:
        assert item.first % block == 0 and 1 <= item.count <= block
        assert item.seed == draw_seed(seed, item.object_id, item.scale, item.first)


@settings(max_examples=200, deadline=None)
@given(pairs_strategy, st.integers(1, 16), st.integers(1, 40))
def test_a_candidate_does_not_depend_on_the_other_objects_or_the_shard_count(pairs, shards, block):
    alone = {p.object_id: _candidates(new_draws([p], {}, block, 5)) for p in pairs}
    together = _candidates(new_draws(pairs, {}, block, 5))
    for p in pairs:
        for key, value in alone[p.object_id].items():
            assert together[key] == value
    cut = assign_shards(new_draws(pairs, {}, block, 5), shards)
    assert _candidates([i for shard in cut for i in shard]) == together


@settings(max_examples=200, deadline=None)
@given(pairs_strategy, st.integers(1, 40), st.integers(0, 40))
def test_growing_a_round_keeps_what_was_drawn_and_adds_only_the_new(pairs, block, extra):
    first = new_draws(pairs, {}, block, 9)
    drawn = {}
    for i in first:
        drawn[i.key] = max(drawn.get(i.key, 0), i.end)
    grown = [ObjectScale(p.object_id, p.object_name, p.scale, p.candidates + extra) for p in pairs]
    added = new_draws(grown, drawn, block, 9)
    before, after = _candidates(first), _candidates(added)
    assert not before.keys() & after.keys()
    assert len(after) == extra * sum(1 for p in pairs if p.candidates + extra > 0 and extra)
    assert new_draws(pairs, drawn, block, 9) == []  # asking again for what is there adds nothing


@settings(max_examples=200, deadline=None)
@given(pairs_strategy, st.integers(1, 16), st.integers(1, 40))
def test_shards_are_contiguous_non_empty_and_balanced(pairs, shards, block):
    items = new_draws(pairs, {}, block, 0)
    cut = assign_shards(items, shards)
    assert [i for shard in cut for i in shard] == items
    assert all(cut) and len(cut) <= shards
    if cut:
        sizes = [sum(i.count for i in shard) for shard in cut]
        assert max(sizes) - min(sizes) <= 2 * block


def test_seeds_and_grasp_ids_change_with_their_inputs():
    assert draw_seed(0, "aa", 0.06, 0) != draw_seed(1, "aa", 0.06, 0) != draw_seed(0, "aa", 0.06, 32)
    assert draw_seed(0, "aa", 0.06, 0) == draw_seed(0, "aa", 0.0600000001, 0)  # one scale key
    assert grasp_id("aa", 0.06, "g1", 0, 1, 2) == grasp_id("aa", 0.06, "g1", 0, 1, 2)
    assert grasp_id("aa", 0.06, "g1", 0, 1, 2) != grasp_id("aa", 0.06, "g1", 1, 1, 2)
    assert grasp_id("aa", 0.06, "g1", 0, 1, 2) != grasp_id("aa", 0.06, "g2", 0, 1, 2)
