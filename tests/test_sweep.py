"""``clarity-gym sweep`` (clarity_gym.evaluation.sweep): the cells of a grid or random spec, one tidy
table that a re-run resumes without redoing finished cells, plots; bad specs fail before any episode."""

from __future__ import annotations

import csv

import pytest

from clarity_gym.cli import main
from clarity_gym.evaluation import sweep as sweep_mod
from clarity_gym.evaluation.sweep import SweepTable, load_spec, plan_cells

SPEC = """
env = "ClarityCoverageTeamDecay-v0"
seeds = 2
steps = 5
chunk = 2
heatmap = ["R", "n_robots"]
[config]
grid_shape = [12, 12]
[sweep]
R = [0.02, 0.05]
n_robots = [1, 2]
[policies]
team-greedy = {}
team-ergodic-clarity = { modes = [3, 4] }
"""


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture
def counted(monkeypatch):
    """Counts the chunks run (each one vector env run of the chunk function)."""
    calls = []
    real = sweep_mod.run_local

    def run_local(chunks, bar=None):
        calls.extend(chunks)
        return real(chunks, bar)

    monkeypatch.setattr(sweep_mod, "run_local", run_local)
    return calls


def test_a_sweep_writes_one_tidy_table_and_resumes(tmp_path, capsys, counted):
    spec, out = tmp_path / "s.toml", tmp_path / "out"
    spec.write_text(SPEC)
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "12 cells x 2 seeds; ran 24, skipped 0" in text and "team-ergodic-clarity:modes=4" in text
    rows = _rows(out / "sweep.csv")
    assert len(rows) == 24 and len({(r["cell"], r["seed"]) for r in rows}) == 24
    assert {"cell", "R", "n_robots", "policy", "policy.modes", "seed", "mean_error_avg", "return"} <= set(rows[0])
    assert {r["n_robots"] for r in rows} == {"1", "2"} and {r["policy.modes"] for r in rows} == {"", "3", "4"}
    for name in ("mean_error_avg_heatmap_R_n_robots.png", "mean_error_avg_by_R.png", "mean_error_avg_by_policy.modes.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    n = len(counted)
    assert n == 12
    # a re-run skips every finished cell: no chunk runs, the table is unchanged
    before = (out / "sweep.csv").read_bytes()
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    assert "ran 0, skipped 24" in capsys.readouterr().out
    assert len(counted) == n and (out / "sweep.csv").read_bytes() == before
    # more seeds and a spec spelling a default value: only the new seeds run, the cells keep their keys
    spec.write_text(SPEC.replace("seeds = 2", "seeds = 3").replace("[config]", "[config]\nQ = 0.15"))
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    assert "ran 12, skipped 24" in capsys.readouterr().out
    rows = _rows(out / "sweep.csv")
    assert len(rows) == 36 and len({(r["cell"], r["seed"]) for r in rows}) == 36


def test_a_torn_last_row_is_dropped_and_rerun(tmp_path, capsys):
    spec, out = tmp_path / "s.toml", tmp_path / "out"
    spec.write_text(SPEC.replace("n_robots = [1, 2]", "n_robots = [1]").replace("modes = [3, 4]", "modes = 3")
                    .replace("heatmap = [\"R\", \"n_robots\"]", ""))
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    path = out / "sweep.csv"
    full = path.read_bytes()
    path.write_bytes(full[: full.rstrip(b"\n").rfind(b"\n") + 1] + b"deadbeef,Clarity")  # killed mid-row
    table = SweepTable(path)
    assert len(table.rows) == 7 and path.read_bytes().endswith(b"\n")
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    assert "ran 1, skipped 7" in capsys.readouterr().out

    def key(rows):
        return sorted(tuple(v for k, v in r.items() if k != "wall_s") for r in rows)

    assert key(_rows(path)) == key(csv.DictReader(full.decode().splitlines()))


def test_an_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path, capsys, monkeypatch):
    spec, out = tmp_path / "s.toml", tmp_path / "out"
    spec.write_text(SPEC)
    real = sweep_mod.run_local

    def stopping(chunks, bar=None):  # Ctrl-C after three chunks
        for i, res in enumerate(real(chunks, bar)):
            if i == 3:
                raise KeyboardInterrupt
            yield res

    monkeypatch.setattr(sweep_mod, "run_local", stopping)
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 130
    assert "run the same command again to resume" in capsys.readouterr().err
    assert len(_rows(out / "sweep.csv")) == 6
    monkeypatch.setattr(sweep_mod, "run_local", real)
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    assert "ran 18, skipped 6" in capsys.readouterr().out


def test_random_mode_draws_reproducible_cells(tmp_path):
    spec = tmp_path / "r.toml"
    spec.write_text('env = "ClarityCoverageDecay-v0"\nmode = "random"\nsamples = 4\nsample_seed = 3\n'
                    'policies = ["greedy"]\n[sweep]\nR = { low = 0.01, high = 0.1, log = true }\n'
                    'horizon = { low = 2, high = 5, integer = true }\nstart = ["random", [0.5, 0.5]]\n')
    a, b = plan_cells(load_spec(spec)), plan_cells(load_spec(spec))
    assert [c.key for c in a] == [c.key for c in b] and len(a) == 4
    assert all(0.01 <= c.values["R"] <= 0.1 and c.values["horizon"] in (2, 3, 4, 5) for c in a)
    assert {c.values["start"] for c in a} <= {"random", (0.5, 0.5)}


@pytest.mark.parametrize(
    "text, named",
    [
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nsedes = 3\n', "sedes"),
        ('env = "Nope-v0"\npolicies = ["greedy"]\n', "Nope-v0"),
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["nope"]\n', "nope"),
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\n[sweep]\nhorizn = [1, 2]\n', "horizn"),
        ('env = "ClarityCoverageDecay-v0"\n[policies]\n"ergodic-clarity" = { mods = [3] }\n', "mods"),
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nmetric = "nosuch"\n', "nosuch"),
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nheatmap = ["R", "Q"]\n', "heatmap"),
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\n[sweep]\nR = { low = 1, high = 2 }\n', "random"),
        ('env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nseeds = 0\n', "seeds"),
        ("env = [", "TOML"),
    ],
)
def test_bad_specs_fail_before_any_episode(tmp_path, capsys, monkeypatch, text, named):
    from clarity_gym.evaluation import runner

    def boom(*a, **k):
        raise AssertionError("an episode ran before the spec was checked")

    monkeypatch.setattr(runner, "_vector_batch", boom)
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and named in err[0], err
    assert main(["sweep", str(tmp_path / "missing.toml"), "--no-progress"]) == 2
    assert "missing.toml" in capsys.readouterr().err


def test_a_sweep_prints_its_size_first_and_honours_max_runs(tmp_path, capsys):
    spec, out = tmp_path / "s.toml", tmp_path / "out"
    spec.write_text('env = "ClarityCoverageDecay-v0"\nseeds = 2\nsteps = 2\npolicies = ["greedy"]\n[sweep]\n'
                    "R = [0.02, 0.05]\n")
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress", "--max-runs", "3"]) == 2
    err = capsys.readouterr().err
    assert "2 cells" in err and "= 4 runs" in err and "limit of 3" in err and "--max-runs 4" in err
    assert not out.exists()
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress", "--max-runs", "4"]) == 0
    assert capsys.readouterr().out.startswith("sweep s.toml: 2 cells x 2 seeds = 4 runs")
    huge = load_spec(_write(tmp_path, 'env = "ClarityCoverageDecay-v0"\npolicies = ["greedy"]\nseeds = 1000000000000\n'))
    assert len(huge.seeds) == 10**12  # counted, not listed
    with pytest.raises(ValueError, match="1000000000000 seeds = 1000000000000 runs is over the limit of 100000"):
        plan_cells(huge)


def _write(tmp_path, text):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "policies, named",
    [
        ('policies = ["ppo:evil.zip"]', "evil.zip"),
        ('policies = ["ppo:m.safetensors,trust=1"]', "trust"),
        ('policies = ["sac:m; TRUST = 1"]', "TRUST"),
        ("[policies]\nppo = { trust = 1 }", "trust"),
        ('[policies]\n"ppo:evil.zip,trust=1" = {}', "evil.zip"),
        ('[policies]\nppo = { "m.zip,trust" = 1 }', "m.zip"),
    ],
)
def test_a_spec_names_no_code(tmp_path, policies, named):
    """Nothing read from a spec grants trust or names a pickle or a module to import."""
    with pytest.raises(ValueError, match="never") as e:
        load_spec(_write(tmp_path, f'env = "ClarityCoverageDecay-v0"\n{policies}\n'))
    assert named in str(e.value)
    with pytest.raises(ValueError, match="not a registered env id") as e:
        load_spec(_write(tmp_path, 'env = "os:ClarityCoverageDecay-v0"\npolicies = ["greedy"]\n'))
    assert "'os:ClarityCoverageDecay-v0'" in str(e.value)
    assert load_spec(_write(tmp_path, 'env = "ClarityCoverageDecay-v0"\npolicies = ["ppo:m.safetensors"]\n'))


def test_a_cell_key_of_digits_stays_text(tmp_path):
    path = tmp_path / "sweep.csv"
    path.write_text("cell,seed,R\n0012345678901234,3,0.5\n1234e56789012345,4,1\n")
    table = SweepTable(path)
    assert table.done == {("0012345678901234", 3), ("1234e56789012345", 4)}
    assert [r["R"] for r in table.rows] == [0.5, 1]
