"""Training stages: logs and plots, kill + resume bit for bit, checkpoints round-trip and refuse bad files,
and the ``ugg`` generator spec on a trained tiny checkpoint."""

import dataclasses
import json
import pickle

import numpy as np
import pytest
import torch

from tests.gen.fixtures import box_with_grasps, repeating_batches
from ugg.conventions import N_CONTACTS
from ugg.gen.model import export_half, load_generator
from ugg.gen.training import (
    LOSS_LOG,
    LOSS_PLOT,
    TrainConfig,
    generator_tensors,
    read_loss_log,
    train_diffusion,
    train_hand_vae,
    train_object_vae,
)
from ugg.generators import make_generator
from ugg.models.checkpoint import CheckpointError, load_checkpoint, safetensors_bytes
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

FAST = dict(preset="tiny", learning_rate=1e-3, min_learning_rate=1e-5, log_every=1)


@pytest.fixture(scope="module")
def data():
    obj, poses, anchors = box_with_grasps(8)
    # 256 of the points keep the tiny stages to a second or two; the networks take any N.
    obj = dataclasses.replace(obj, points=obj.points[:256].copy(), normals=obj.normals[:256].copy())
    return obj, repeating_batches(obj, poses, anchors, 4)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, data):
    _, batches = data
    root = tmp_path_factory.mktemp("ugg")
    train_hand_vae(TrainConfig(**FAST, steps=4, checkpoint_every=2), batches, root / "hand")
    train_object_vae(TrainConfig(**FAST, steps=4, checkpoint_every=2), batches, root / "object")
    metrics = train_diffusion(
        TrainConfig(**FAST, steps=4, checkpoint_every=2), batches, root / "gen", hand_vae_dir=root / "hand", object_vae_dir=root / "object"
    )
    return root, metrics


def test_each_stage_logs_every_step_and_plots(trained):
    root, metrics = trained
    for stage in ("hand", "object", "gen"):
        records = read_loss_log(root / stage / LOSS_LOG)
        assert [r["step"] for r in records] == [1, 2, 3, 4]
        assert all(np.isfinite(r["loss"]) for r in records)
        assert (root / stage / LOSS_PLOT).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(metrics) >= {"loss", "hand", "anchors", "object_global", "object_local"}
    config = json.loads((root / "gen" / "config.json").read_text())
    assert config["kind"] == "ugg-generator" and config["config"]["preset"] == "tiny"
    assert set(config["config"]["vae_sources"]) == {"hand_vae", "object_vae"}


class _Killed(Exception):
    pass


def _dies_at(batches, kill_step, training_call):
    """A source whose ``training_call``-th iterator (the diffusion stage first reads calibration
    batches through another) raises at ``kill_step``, as a killed process would stop."""
    calls = []

    def source(first_step):
        calls.append(first_step)
        for step, batch in enumerate(batches(first_step), start=first_step):
            if len(calls) == training_call and step == kill_step:
                raise _Killed
            yield batch

    return source


@pytest.mark.parametrize("stage", ["hand", "gen"])
def test_killed_run_resumes_to_the_same_bytes(tmp_path, trained, data, stage):
    root, _ = trained
    _, batches = data
    config = TrainConfig(**FAST, steps=6, checkpoint_every=2)

    def run(out, source):
        if stage == "hand":
            return train_hand_vae(config, source, out)
        return train_diffusion(config, source, out, hand_vae_dir=root / "hand", object_vae_dir=root / "object")

    run(tmp_path / "straight", batches)
    with pytest.raises(_Killed):
        # after the state of step 2, before step 4's
        run(tmp_path / "killed", _dies_at(batches, 3, training_call=1 if stage == "hand" else 2))
    assert (tmp_path / "killed" / "resume" / "LATEST").read_text() == "step-00000002"
    run(tmp_path / "killed", batches)
    for name in ("model.safetensors", "config.json", LOSS_LOG):
        assert (tmp_path / "killed" / name).read_bytes() == (tmp_path / "straight" / name).read_bytes(), name


def test_resume_refuses_other_training_settings(tmp_path, data):
    _, batches = data
    train_hand_vae(TrainConfig(**FAST, steps=2, checkpoint_every=1), batches, tmp_path)
    with pytest.raises(CheckpointError, match="other settings"):
        train_hand_vae(TrainConfig(**{**FAST, "learning_rate": 0.5}, steps=3, checkpoint_every=1), batches, tmp_path)


def test_generator_checkpoint_round_trips_bit_for_bit_and_in_fp16(tmp_path, trained):
    root, _ = trained
    saved, document = load_checkpoint(root / "gen", "ugg-generator")
    model = load_generator(root / "gen")
    loaded = generator_tensors(model.codec, model.denoiser)
    assert loaded.keys() == saved.keys()
    assert all(torch.equal(loaded[name], saved[name]) and loaded[name].dtype == saved[name].dtype for name in saved)
    assert model.weights_sha256 == document["weights_sha256"]
    half = export_half(root / "gen", tmp_path / "half")
    assert half["precision"] == "fp16" and half["exported_from"] == document["weights_sha256"]
    reloaded = generator_tensors(*(lambda m: (m.codec, m.denoiser))(load_generator(tmp_path / "half")))
    for name, value in saved.items():
        expected = value.half().float() if value.is_floating_point() else value
        assert torch.equal(reloaded[name], expected), name


def _one_line_refusal(directory):
    with pytest.raises(CheckpointError) as error:
        load_generator(directory)
    assert "\n" not in str(error.value) and str(directory) in str(error.value)
    return str(error.value)


def test_corrupt_or_foreign_checkpoints_are_refused_in_one_line(tmp_path, trained):
    import shutil

    root, _ = trained
    for name, damage in {
        "flipped": lambda data: data[:-1] + bytes([data[-1] ^ 1]),
        "truncated": lambda data: data[: len(data) // 2],
        "pickle": lambda data: pickle.dumps({"denoiser.x": np.zeros(3)}),
    }.items():
        folder = tmp_path / name
        shutil.copytree(root / "gen", folder)
        (folder / "model.safetensors").write_bytes(damage((folder / "model.safetensors").read_bytes()))
        message = _one_line_refusal(folder)
        assert {"flipped": "does not match", "truncated": "truncated", "pickle": "pickle"}[name] in message
    assert "kind 'ugg-hand-vae'" in _one_line_refusal(root / "hand")


def test_a_safetensors_header_length_ending_in_0x80_is_not_taken_for_a_pickle():
    from ugg.models.checkpoint import load_safetensors_bytes

    data = next(b for n in range(1, 400) if (b := safetensors_bytes({"x" * n: torch.zeros(1)}))[0] == 0x80)
    assert len(load_safetensors_bytes(data, "test")) == 1


def test_ugg_spec_overrides_and_seeded_blocks(trained, data, monkeypatch):
    root, _ = trained
    obj, _ = data
    generator = make_generator(f"ugg:{root / 'gen'},sampler=ddpm,tta_steps=2,batch_size=4")
    assert generator.id == "ugg-v4"
    params = generator.params_dict()
    assert params["sampler"] == "ddpm" and params["steps"] == 200 and params["tta_steps"] == 2
    assert params["checkpoint"] == json.loads((root / "gen" / "config.json").read_text())["weights_sha256"]
    fast = make_generator(f"ugg:{root / 'gen'},steps=3,tta_steps=1,batch_size=4")
    five, four = fast.sample(obj, 5, seed=7), fast.sample(obj, 4, seed=7)
    assert five.hand_poses.shape == (5, SHADOW.pose_dim) and five.contact_anchors.shape == (5, N_CONTACTS, 3)
    # A partial block is drawn at its own size (ugg-v2), not at batch_size and cut (ugg-v1).
    drawn, grasps = [], type(fast).grasps

    def spied(self, points, generator, batch, **kw):
        drawn.append(batch)
        return grasps(self, points, generator, batch, **kw)

    monkeypatch.setattr(type(fast), "grasps", spied)
    assert fast.sample(obj, 5, seed=7).hand_poses.shape == (5, SHADOW.pose_dim) and drawn == [4, 1]
    assert np.array_equal(five.hand_poses[:4], four.hand_poses)  # a whole block does not depend on what follows
    assert np.array_equal(five.contact_anchors[:4], four.contact_anchors)
    assert not np.array_equal(fast.sample(obj, 4, seed=8).hand_poses, four.hand_poses)
    for bad in (",steps=x", ",colour=3", ",sampler=euler"):
        with pytest.raises(ValueError):
            make_generator(f"ugg:{root / 'gen'}{bad}")
