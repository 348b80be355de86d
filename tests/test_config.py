import pytest

from hfgat.errors import ConfigError
from sim_world import spec


def test_defaults_and_overrides():
    s = spec.load(None)
    assert s.scenario == "swap" and s.uavs == 20
    s = spec.load("urban", {"uavs": 7, "seed": 3, "duration": None})
    assert (s.scenario, s.uavs, s.seed, s.duration) == ("urban", 7, 3, 180.0)
    assert spec.from_plain(s.to_dict()) == s


def test_layout_is_reproducible_from_the_seed():
    a, b, c = (spec.load("urban", {"uavs": 20, "seed": sd}).build() for sd in (4, 4, 5))
    assert (a.starts == b.starts).all() and (a.boxes == b.boxes).all()
    assert not (a.starts == c.starts).all()


def write(tmp_path, text):
    f = tmp_path / "s.toml"
    f.write_text(text)
    return str(f)


@pytest.mark.parametrize("text,match", [
    ('scenario = "swap"\nbogus = 1\n', "unknown key 'bogus'"),
    ('scenario = "swap"\n[radio]\nrange = 5\n', "unknown key 'range'; accepted:"),
    ('scenario = "swap"\n[params]\nshape = "cube"\n', "'circle' or 'sphere'"),
    ('scenario = "swap"\nuavs = -3\n', "positive integer"),
    ('scenario = "swap"\nuavs = "ten"\n', "expected an integer"),
    ('scenario = "swap"\n[radio]\nbase_loss = 2.0\n', r"probability in \[0, 1\]"),
    ('scenario = "swap"\n[[faults]]\nat = 1.0\npartition = "q:1"\n', "partition"),
    ('scenario = "nosuch"\n', "unknown scenario"),
    ('uavs = 3\n', "expected a key scenario"),
    ('scenario = "swap\n', "invalid TOML"),
    ('scenario = "swap"\n[world]\nphysics_hz = 15.0\n', "multiple of decision_hz|physics_hz >= decision_hz"),
])
def test_bad_scenario_files_name_the_problem(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        spec.load(write(tmp_path, text))


def test_a_full_file_with_jamming_and_faults_loads(tmp_path):
    s = spec.load(write(tmp_path, """
scenario = "crossing"
uavs = 8
[radio]
base_loss = 0.1
latency_ms = 50.0
[[radio.jamming]]
center = [0.0, 0.0, 50.0]
radius = 30.0
loss = 0.8
[[faults]]
at = 5.0
partition = "x:0"
"""))
    assert s.radio.jamming[0].radius == 30.0 and s.faults[0].partition == "x:0"
    assert s.build().n == 8
