"""The UGG checkpoint shipped with the package (``--generator ugg``): small, fp16, traceable, and it samples."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tests.factories import json_strings
from ugg.gen.generator import SHIPPED_CHECKPOINT
from ugg.generators import describe_generator, make_generator

SHIPPED = Path(SHIPPED_CHECKPOINT)


def test_the_shipped_generator_is_small_fp16_and_records_its_data_split_and_command():
    assert (SHIPPED / "model.safetensors").stat().st_size <= 8 * 2**20
    document = json.loads((SHIPPED / "config.json").read_text())
    from ugg.gen.config import PRESETS

    assert document["precision"] == "fp16" and document["config"]["preset"] in PRESETS
    assert document["command"] == "ugg-pipeline train-gen"
    split = document["data_digests"]["split"]
    assert split["validation_objects"] and not set(split["validation_objects"]) & set(split["train_objects"])
    assert all(len(digest) == 64 for digest in document["data_digests"]["shards"].values())
    assert not [text for text in json_strings(document) if Path(text).is_absolute()], "a machine folder in config.json"



def test_a_bare_ugg_spec_names_the_shipped_weights_and_samples_grasps():
    identity = describe_generator("ugg:,steps=2,tta_steps=1,batch_size=2")
    document = json.loads((SHIPPED / "config.json").read_text())
    assert identity.checkpoint_sha256 == document["weights_sha256"] and identity.id == "ugg-v4"
    generator = make_generator("ugg:,steps=2,tta_steps=1,batch_size=2")
    from tests.seed.objects import box_object

    candidates = generator.sample(box_object(0.08), 3, seed=0)
    assert candidates.hand_poses.shape == (3, 31) and np.isfinite(candidates.hand_poses).all()
    assert candidates.contact_anchors.shape == (3, 5, 3)
