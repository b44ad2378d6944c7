import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError


def test_default_config_loads():
    cfg = load_config()
    assert cfg.estimate.estimator == "csa6d"
    assert cfg.zenoh.mode == "peer" and cfg.zenoh.multicast_scouting is False
    assert cfg.source.sync_tolerance_ms == 10.0
    assert cfg.estimate.csa6d.checkpoint == "auto" and cfg.segment.checkpoint == "auto"   # pipeline.model_choice


def test_overrides_apply_with_types():
    cfg = load_config(overrides=["estimate.estimator=oracle", "estimate.oracle.outlier_rate=0.25",
                                 "source.max_in_flight=2", 'zenoh.connect=["tcp/127.0.0.1:7447"]'])
    assert cfg.estimate.estimator == "oracle" and cfg.estimate.oracle.outlier_rate == 0.25
    assert cfg.source.max_in_flight == 2 and cfg.zenoh.connect == ("tcp/127.0.0.1:7447",)


@pytest.mark.parametrize("override, fragment", [
    ("source.colour_topic=x", "source.colour_topic: unknown key"),
    ("estimate.estimator=magic", "estimate.estimator: expected 'csa6d' or 'oracle', got 'magic'"),
    ("source.max_in_flight=0", "source.max_in_flight: expected an integer >= 1, got 0"),
    ("source.max_in_flight=two", "source.max_in_flight: expected an integer"),
    ("estimate.oracle.outlier_rate=2.0", "estimate.oracle"),
    ("nosuchsection.key=1", "nosuchsection: unknown key"),
    ("track.filter.sigma_foo=1.0", "track.filter"),
    ("source.max_frames=-3", "source.max_frames: expected an integer >= 0 (0 = all), got -3"),
    ("run.stall_timeout_s=0", "run.stall_timeout_s: expected a number > 0 (seconds), got 0"),
    ("run.start_timeout_s=-1", "run.start_timeout_s: expected a number > 0 (seconds), got -1"),
    ("run.max_restarts=-1", "run.max_restarts: expected an integer >= 0, got -1"),
])
def test_bad_keys_and_values_are_named(override, fragment):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    assert fragment in str(e.value)


def test_bad_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[source\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(str(p))
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(str(tmp_path / "missing.toml"))


def test_set_errors_name_the_command_line_not_the_file(tmp_path):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=["source.max_frames=-3"])
    assert str(e.value).startswith("--set source.max_frames=-3: ") and "config.toml" not in str(e.value)
    bad = tmp_path / "c.toml"
    bad.write_text("[source]\nmax_frames = -1\n")
    with pytest.raises(ConfigError, match=r"c.toml: source.max_frames: expected an integer >= 0"):
        load_config(str(bad), overrides=["source.rate=2.0"])


def test_the_code_defaults_are_the_shipped_files():
    """Every key left out of a user's file means what pipeline/config.toml says: the sections'
    code defaults and the shipped file agree, key by key, and every table is a typed section."""
    import dataclasses
    import os
    from configuration import Section
    from pipeline.config import DEFAULT_CONFIG, PipelineConfig, load_config
    shipped = load_config().to_dict()
    code = PipelineConfig.from_dict({"base_dir": os.path.dirname(DEFAULT_CONFIG)}).to_dict()
    assert shipped == code

    def tables(section, path=""):
        for f in dataclasses.fields(section):
            v = getattr(section, f.name)
            assert not isinstance(v, dict), f"{path}{f.name} is a plain table"
            if isinstance(v, Section):
                yield f"{path}{f.name}"
                yield from tables(v, f"{path}{f.name}.")
    found = set(tables(load_config()))
    assert {"estimate.icp_refine", "estimate.verify", "track.filter", "track.tracker", "track.odometry",
            "zenoh.tls", "zenoh.auth", "segment.regions"} <= found


def test_a_key_that_nothing_reads_is_refused():
    from pipeline.config import load_config
    from pipeline.errors import ConfigError
    with pytest.raises(ConfigError, match=r"track.odometry.source"):
        load_config(overrides=['track.odometry.source="odometry"'])
