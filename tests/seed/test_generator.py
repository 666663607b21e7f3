import numpy as np
import pytest
import torch

from tests.seed.objects import box_object
from ugg.conventions import N_CONTACTS, POSE_ROT6D
from ugg.generators import make_generator
from ugg.hand.distance import anchor_distance, max_penetration, primitive_signed_distances
from ugg.hand.geometry import primitives
from ugg.seed import SeedGenerator, SeedParams
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

#: Few iterations: these tests check contracts, not grasp quality.
_QUICK = SeedParams(iterations=15, batch_size=6)


@pytest.fixture(scope="module")
def box():
    return box_object()


def test_spec_seed_is_the_seed_generator_with_default_params():
    generator = make_generator("seed")
    assert isinstance(generator, SeedGenerator) and generator.id == "seed-v3"
    assert generator.params == SeedParams()


def test_same_seed_gives_bitwise_identical_candidates(box):
    first = SeedGenerator(_QUICK).sample(box, 8, seed=11)
    second = SeedGenerator(_QUICK).sample(box, 8, seed=11)
    assert first.hand_poses.tobytes() == second.hand_poses.tobytes()
    assert first.contact_anchors.tobytes() == second.contact_anchors.tobytes()
    assert not np.array_equal(first.hand_poses, SeedGenerator(_QUICK).sample(box, 8, seed=12).hand_poses)


def test_thread_count_does_not_change_the_poses(box):
    before = torch.get_num_threads()
    params = SeedParams(iterations=8, batch_size=32)
    one = SeedGenerator(params, num_threads=1).sample(box, 32, seed=3)
    two = SeedGenerator(params, num_threads=2).sample(box, 32, seed=3)
    assert one.hand_poses.tobytes() == two.hand_poses.tobytes()
    assert one.contact_anchors.tobytes() == two.contact_anchors.tobytes()
    assert torch.get_num_threads() == before


def test_the_first_batches_do_not_depend_on_how_many_follow(box):
    more = SeedGenerator(_QUICK).sample(box, 9, seed=4)
    fewer = SeedGenerator(_QUICK).sample(box, 6, seed=4)
    assert np.array_equal(more.hand_poses[:6], fewer.hand_poses)


def test_candidates_keep_the_contract(box):
    candidates = SeedGenerator(_QUICK).sample(box, 7, seed=0)
    assert candidates.hand_poses.shape == (7, SHADOW.pose_dim) and candidates.hand_poses.dtype == np.float32
    assert candidates.contact_anchors.shape == (7, N_CONTACTS, 3)
    columns = candidates.hand_poses[:, POSE_ROT6D].reshape(7, 2, 3)
    assert np.allclose(np.linalg.norm(columns, axis=2), 1, atol=1e-5)
    assert np.allclose((columns[:, 0] * columns[:, 1]).sum(axis=1), 0, atol=1e-5)
    # Every anchor is an object point.
    points = {tuple(p) for p in box.points}
    assert all(tuple(a) in points for a in candidates.contact_anchors.reshape(-1, 3))
    assert len(SeedGenerator(_QUICK).sample(box, 0, seed=0)) == 0


def _fingers_touching(pose: torch.Tensor, points: torch.Tensor, within_m: float) -> torch.Tensor:
    """Per hand, how many of the five fingers have a phalanx within ``within_m`` of an object point."""
    near = (primitive_signed_distances(SHADOW, pose, points) > -within_m).any(dim=1)
    links = primitives(SHADOW, torch.device("cpu"), torch.float32).link.tolist()
    counts = []
    for hand in near:
        fingers = {SHADOW.link_names[link][7:9] for link, close in zip(links, hand.tolist()) if close}
        counts.append(len(fingers & {"ff", "mf", "rf", "lf", "th"}))
    return torch.tensor(counts)


def test_optimised_box_grasps_touch_with_several_fingers_without_penetrating(box):
    candidates = SeedGenerator(SeedParams(batch_size=16)).sample(box, 16, seed=0)
    pose, points = torch.as_tensor(candidates.hand_poses), torch.as_tensor(box.points)
    with torch.no_grad():
        shallow = max_penetration(SHADOW, pose, points) < 0.005
        several = _fingers_touching(pose, points, within_m=0.005) >= 3
        anchors_close = anchor_distance(SHADOW, pose, torch.as_tensor(candidates.contact_anchors)) <= SeedParams().anchor_eta_m
    assert (shallow & several).float().mean() >= 0.6
    assert anchors_close.all(dim=1)[shallow & several].all()
