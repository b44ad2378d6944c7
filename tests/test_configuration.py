"""The one configuration mechanism (package ``configuration``): messages, --set, --print-config, schema."""
import dataclasses
import json
import tomllib
from pathlib import Path

import pytest

import configuration
from configuration import load, to_toml
from csa6d.errors import CSA6DError
from csa6d.training_config import TrainConfig, TrainConfigError
from pipeline.cli import main as cli_main
from pipeline.config import PipelineConfig, load_config
from pipeline.errors import ConfigError, PipelineError
from recordings.errors import RecordingError
from recordings.synth import SynthConfig, SynthConfigError
from tests.helpers import SYNTH_TRAIN_VAL_TOML
from tracking.config import FilterConfig, TrackerConfig
from tracking.errors import ConfigError as TrackingConfigError, TrackingError

ROOT = Path(__file__).resolve().parents[1]


def test_messages_name_the_file_the_key_and_the_closest_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[track.filtr]\n[source]\nmax_in_flight = 2.5\nrate = 0\n")
    with pytest.raises(ConfigError) as e:
        load_config(str(p))
    assert str(e.value).splitlines() == [           # one line per problem, each with the file
        f"{p}: source.max_in_flight: expected an integer >= 1, got 2.5",
        f"{p}: source.rate: expected a number > 0, got 0",
        f"{p}: track.filtr: unknown key; did you mean 'filter'?"]
    p.write_text("[estimate.oracle]\nrotation_sigma_deg = 'x'\n[nosuch]\n")
    with pytest.raises(ConfigError) as e:
        load_config(str(p))
    assert str(e.value).splitlines() == [
        f"{p}: estimate.oracle.rotation_sigma_deg: expected a number >= 0, got 'x'",
        f"{p}: nosuch: unknown key (known: source, segment, estimate, track, sink, zenoh, run, ros2)"]


def test_set_values_are_checked_like_the_file():
    with pytest.raises(ConfigError) as e:
        load_config(overrides=["source.max_in_flight=two", "source.rate=2"])
    assert str(e.value) == "--set source.max_in_flight=two: source.max_in_flight: expected an integer >= 1, got 'two'"
    with pytest.raises(ConfigError, match=r"^--set estimate\.verify\.tau=0: estimate\.verify\.tau: expected a number "
                                          r"> 0 \(metres\), got 0$"):
        load_config(overrides=["estimate.verify.tau=0"])
    with pytest.raises(ConfigError, match="expected section.key=value"):
        load_config(overrides=["source.rate"])
    cfg = load_config(overrides=["run.run_id=bare-word", 'zenoh.listen=["tcp/127.0.0.1:7447"]'])
    assert cfg.run.run_id == "bare-word" and cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)


def test_training_and_synth_messages_have_the_same_format(tmp_path):
    p = tmp_path / "train.toml"
    p.write_text(SYNTH_TRAIN_VAL_TOML + "[optim]\nlrr = 1e-3\n")
    with pytest.raises(TrainConfigError) as e:
        TrainConfig.from_toml(p)
    assert str(e.value) == f"{p}: optim.lrr: unknown key; did you mean 'lr'?"
    with pytest.raises(TrainConfigError, match=r"^--set data\.train\.seeds=\[\]: data\.train\[0\]\.seeds: a synth "
                                               r"source needs seeds$"):
        TrainConfig.from_toml(None, ["data.train.seeds=[]"])
    with pytest.raises(TrainConfigError, match=r"model\.up_channels: expected a list of 3 items, got \[1, 2\]"):
        TrainConfig.from_dict({"model": {"up_channels": [1, 2]}})
    with pytest.raises(TrainConfigError, match=r"model\.up_channels\[1\]: expected an integer > 0, got 0"):
        TrainConfig.from_dict({"model": {"up_channels": [1, 0, 2]}})
    with pytest.raises(SynthConfigError, match=r"^SynthConfig\.camera: expected 'handheld', 'orbit' or 'static', "
                                               r"got 'drone'$"):
        SynthConfig(camera="drone")


@pytest.mark.parametrize("value", [2.0, True, "2"])
def test_integers_refuse_floats_bools_and_strings(value):
    with pytest.raises(TrackingConfigError, match=rf"^track\.tracker\.n_init: expected an integer >= 1, got {value!r}$"):
        TrackerConfig.from_dict({"n_init": value})


def test_numbers_take_integers_lists_make_tuples_and_enums_take_values():
    assert FilterConfig.from_dict({"gate_chi2": 12}).gate_chi2 == 12.0
    assert FilterConfig(motion_model="decoupled").motion_model.value == "decoupled"
    assert SynthConfig(objects=["box", "can"]).objects == ("box", "can")
    with pytest.raises(TrackingConfigError, match="expected a finite number"):
        FilterConfig.from_dict({"max_dt": float("inf")})


def test_room_errors_stay_catchable_as_before():
    for room, err in ((PipelineError, ConfigError), (TrackingError, TrackingConfigError), (CSA6DError, TrainConfigError),
                      (RecordingError, SynthConfigError)):
        assert issubclass(err, room) and issubclass(err, configuration.ConfigError)


def _printed(capsys, argv, path):
    assert cli_main(argv) == 0
    path.write_text(capsys.readouterr().out)
    return path


def test_print_config_loads_back_to_the_same_config(tmp_path, capsys):
    sets = ["track.mode=estimate", "estimate.verify.hold_margin=0", "track.filter.gate_chi2=12.5",
            'zenoh.connect=["tcp/127.0.0.1:7447"]']
    want = load_config(overrides=sets)
    got = load_config(str(_printed(capsys, ["run", "--print-config", *sum([["--set", s] for s in sets], [])],
                                   tmp_path / "run.toml")))
    assert dataclasses.replace(got, base_dir=want.base_dir) == want and got.track.filter.gate_chi2 == 12.5

    # training: paths are printed absolute (a default one as used, relative to the working folder)
    train = ["--config", str(ROOT / "configs" / "train-demo.toml"), "--set", "optim.lr=1e-3"]
    printed = _printed(capsys, ["train", "--print-config", *train], tmp_path / "train.toml")
    again = TrainConfig.from_toml(printed)
    assert again.to_toml() == printed.read_text() and again.optim.lr == 1e-3
    assert again.to_dict() == TrainConfig.from_toml(train[1], ["optim.lr=1e-3"]).to_dict()
    seg = ["--config", str(ROOT / "configs" / "train-seg-ycbv-rgbd.toml")]
    printed = _printed(capsys, ["train-seg", "--print-config", *seg], tmp_path / "seg.toml")
    assert TrainConfig.from_toml(printed).to_dict() == TrainConfig.from_toml(seg[1]).to_dict()

    printed = _printed(capsys, ["synth", "--print-config", "--frames", "5", "--objects", "box,can",
                                "--set", "depth_noise=false"], tmp_path / "synth.toml")
    assert load(SynthConfig, printed) == SynthConfig(frames=5, objects=("box", "can"), depth_noise=False)
    assert cli_main(["synth", "--print-config", "--config", str(printed), "--set", "camra=orbit"]) == 2
    assert "--set camra=orbit: camra: unknown key; did you mean 'camera'?" in capsys.readouterr().err


def test_to_toml_writes_nested_tables_and_arrays_of_tables():
    d = {"a": 1, "t": {"x": [1.5, 2.0], "s": 'q"\\', "empty": {}, "deep": {"b": True}},
         "items": [{"k": "v"}, {"k": "w", "sub": {"n": 0}}]}
    assert tomllib.loads(to_toml(d)) == d


def test_committed_schema_is_current_and_covers_the_tables(capsys):
    from pipeline.commands.config import schema_text
    committed = (ROOT / "docs" / "config.schema.json").read_text()
    assert committed == schema_text("pipeline") + "\n", "regenerate: csa6d config schema > docs/config.schema.json"
    assert (ROOT / "pipeline" / "config.toml").read_text().startswith("#:schema ../docs/config.schema.json\n")
    schema = json.loads(committed)
    assert schema["additionalProperties"] is False and "base_dir" not in schema["properties"]
    assert schema["$defs"]["FilterConfig"]["properties"]["gate_chi2"]["exclusiveMinimum"] == 0   # track.filter keys
    assert cli_main(["config", "schema", "train"]) == 0
    train = json.loads(capsys.readouterr().out)
    assert "preset" in train["$defs"]["ModelConfig"]["properties"]
    assert PipelineConfig.from_dict(tomllib.loads((ROOT / "pipeline" / "config.toml").read_text())) == \
        dataclasses.replace(load_config(), base_dir=PipelineConfig().base_dir)
