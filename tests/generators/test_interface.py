import json
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from ugg.conventions import N_CONTACTS
from ugg.generators import (
    KNOWN_SPECS,
    Candidates,
    Generator,
    GeneratorSpec,
    check_generator,
    make_generator,
    parse_spec,
)
from ugg.generators.spec import field_types, parse_overrides, with_values
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def test_candidates_accept_the_contract_shapes_with_or_without_anchors():
    poses = np.zeros((3, SHADOW.pose_dim), np.float32)
    assert len(Candidates(poses, np.zeros((3, N_CONTACTS, 3), np.float32))) == 3
    assert Candidates(poses, None).contact_anchors is None


@pytest.mark.parametrize(
    "poses, anchors",
    [
        (np.zeros((3, SHADOW.pose_dim), np.float64), None),
        (np.zeros((3, 9), np.float32), None),
        (np.full((3, SHADOW.pose_dim), np.nan, np.float32), None),
        (np.zeros((3, SHADOW.pose_dim), np.float32), np.zeros((2, N_CONTACTS, 3), np.float32)),
        (np.zeros((3, SHADOW.pose_dim), np.float32), np.zeros((3, N_CONTACTS, 3), np.float64)),
    ],
    ids=["float64 poses", "short poses", "nan poses", "anchor count", "float64 anchors"],
)
def test_candidates_refuse_anything_else(poses, anchors):
    with pytest.raises(ValueError):
        Candidates(poses, anchors)


@dataclass(frozen=True)
class _Params:
    width: float = 0.5
    ranges: tuple[float, float] = (0.0, 1.0)


class _Constant(Generator):
    id = "constant-v1"

    def __init__(self):
        self.params = _Params()

    def sample(self, obj, n, seed):
        return Candidates(np.zeros((n, SHADOW.pose_dim), np.float32), None)


def test_params_are_canonical_json_and_a_plain_dict():
    generator = _Constant()
    assert generator.params_json() == '{"ranges":[0.0,1.0],"width":0.5}'
    assert generator.params_dict() == json.loads(generator.params_json()) == {"ranges": [0.0, 1.0], "width": 0.5}


def test_unknown_spec_names_every_known_form():
    with pytest.raises(ValueError) as error:
        make_generator("diffusion:latest")
    for form in KNOWN_SPECS:
        assert form in str(error.value)
    assert set(KNOWN_SPECS) == {"seed[:KEY=VALUE...]", "dexgraspnet:DIR", "ugg[:DIR][,KEY=VALUE...]"}


@pytest.mark.parametrize("spec", ["dexgraspnet", "dexgraspnet:", "seed:fast"])
def test_malformed_specs_are_refused_with_the_expected_form(spec):
    with pytest.raises(ValueError, match=r"dexgraspnet:DIR|KEY=VALUE"):
        make_generator(spec)


def test_dexgraspnet_spec_with_a_missing_folder_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        make_generator(f"dexgraspnet:{tmp_path / 'nowhere'}")


def test_importing_the_package_and_resolving_a_replay_leaves_torch_unimported(tmp_path):
    (tmp_path / "code.npy").write_bytes(b"")
    script = (
        "import sys; import ugg.generators as g; g.make_generator(sys.argv[1]); "
        "print('torch' in sys.modules)"
    )
    result = subprocess.run(
        [sys.executable, "-c", script, f"dexgraspnet:{tmp_path}"], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "False"


def test_seed_spec_overrides_numeric_params_and_refuses_bad_values():
    generator = make_generator("seed:iterations=40,batch_size=8")
    assert (generator.params.iterations, generator.params.batch_size) == (40, 8)
    with pytest.raises(ValueError, match="iterations needs a whole number"):
        make_generator("seed:iterations=many")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        make_generator("seed:optimizer=adam")
    nested = make_generator("seed:optimizer.restarts=3,weights.pen=50")
    assert (nested.params.optimizer.restarts, nested.params.weights.pen) == (3, 50.0)
    assert nested.params.optimizer.learning_rate == make_generator("seed").params.optimizer.learning_rate
    with pytest.raises(ValueError, match="invalid Adam restarts"):
        make_generator("seed:optimizer.restarts=0")


@pytest.mark.parametrize(
    "spec", ["diffusion:latest", "dexgraspnet", "seed:fast", "seed:iterations=many", "seed:optimizer.restarts=0",
             "seed:iterations=-1"],
)
def test_check_generator_refuses_what_make_generator_refuses_with_the_same_message(spec):
    with pytest.raises(ValueError) as made:
        make_generator(spec)
    with pytest.raises(ValueError) as checked:
        check_generator(spec)
    assert str(checked.value) == str(made.value)


def test_checking_seed_specs_leaves_torch_unimported():
    script = (
        "import sys; import ugg.generators as g; g.check_generator('seed:iterations=40,weights.pen=5'); "
        "g.check_generator('seed')\n"
        "try: g.check_generator('seed:iterations=x')\n"
        "except ValueError: print('refused', 'torch' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "refused False"


@dataclass(frozen=True)
class _Inner:
    rate: float = 0.5


@dataclass(frozen=True)
class _SpecParams:
    steps: int = 3
    sampler: str = "ddim"
    early_stop: bool = False
    limit: int | None = None
    inner: _Inner = _Inner()
    window: tuple[float, float] = (0.0, 1.0)


def test_one_parser_types_every_field_from_the_dataclass_bool_included():
    spec = GeneratorSpec.parse("ugg:/ckpt,steps=20,early_stop=true,limit=none,inner.rate=2,sampler=ddpm")
    assert (spec.name, spec.directory) == ("ugg", "/ckpt")
    assert parse_overrides(spec, _SpecParams) == {"steps": 20, "early_stop": True, "limit": None, "inner.rate": 2.0,
                                              "sampler": "ddpm"}
    assert field_types(_SpecParams) == {"steps": int, "sampler": str, "early_stop": bool, "limit": int,
                                    "inner.rate": float}  # the tuple is no spec key
    assert with_values(_SpecParams(), {"inner.rate": 2.0, "early_stop": True}) == _SpecParams(early_stop=True, inner=_Inner(2.0))
    with pytest.raises(ValueError, match=r"unknown key 'colour'; KEY=VALUE with KEY one of early_stop, inner.rate"):
        parse_overrides(GeneratorSpec.parse("ugg:,colour=red"), _SpecParams)
    with pytest.raises(ValueError, match="early_stop needs true or false, got 'maybe'"):
        parse_overrides(GeneratorSpec.parse("ugg:,early_stop=maybe"), _SpecParams)
    with pytest.raises(ValueError, match="steps needs a whole number"):
        parse_overrides(GeneratorSpec.parse("ugg:,steps=2.5"), _SpecParams)


@pytest.mark.parametrize("text", ["seed", "seed:iterations=300,weights.pen=50", "ugg", "ugg:,steps=2", "ugg:/a/b",
                                  "ugg:/a/b,steps=2,tta_steps=0", "dexgraspnet:/data"])
def test_the_formatter_gives_back_what_the_parser_read(text):
    spec = parse_spec(text)[1]
    assert spec.format() == text and GeneratorSpec.parse(spec.format(), takes_directory=spec.takes_directory) == spec
    assert parse_spec("ugg,steps=2")[1] == parse_spec("ugg:,steps=2")[1]


def test_with_overrides_drops_the_old_value_and_appends_the_new_one():
    spec = GeneratorSpec.parse("ugg:/ckpt,tta_steps=50,steps=4")
    assert spec.with_overrides(tta_steps=0, early_stop=True).format() == "ugg:/ckpt,steps=4,tta_steps=0,early_stop=true"
    assert GeneratorSpec.parse("seed:iterations=3", takes_directory=False).overrides == (("iterations", "3"),)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        GeneratorSpec.parse("ugg:/ckpt,steps")
