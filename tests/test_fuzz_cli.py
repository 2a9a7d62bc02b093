"""Property-based tests of the command line's invariant (README, "Bad input"):

    every command either exits 0 with every promised output complete and loadable, or exits 2
    with one line on stderr that names the parameter or path, and leaves nothing new or
    half-written (an existing result folder exactly as it was).

hypothesis generates ``--set`` assignments over every parameter and option name, whole TOML
documents for simulate, sweep and tune (missing sections, unknown keys, wrong types, empty axis
ranges, inverted bounds) and output paths. The generation is derandomised (``derandomize=True``,
no example database), so a failure reproduces on every machine; the inputs that once broke the
invariant are pinned with ``@example``. Solves are a few steps long (t1 = 2 ms); the cost is the
compilation, shared by every example of a test in one process.

Case counts: ``pytest tests/test_fuzz_cli.py --hypothesis-show-statistics``.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import tomli_w  # noqa: E402

from ctrljax.cli import main  # noqa: E402
from ctrljax.config import load_config  # noqa: E402
from ctrljax.params import C_HAT_LAWS, CONTROLLERS, HYSTERESIS_FORMS, OPTION_FIELDS, READINGS, SOLVERS  # noqa: E402
from ctrljax.params import ParameterError  # noqa: E402
from ctrljax.sweep import SWEEP_KEYS, load_sweep  # noqa: E402
from ctrljax.tuning.spec import OBJECTIVE_DEFAULTS, SCENARIO_KEYS, TRAINABLE, TUNE_KEYS, WEIGHT_DEFAULTS  # noqa: E402

EX = "ex1-feasible"
CFG = load_config(EX)
PARAM_NAMES = sorted(CFG.specs)
OPTION_NAMES = sorted(OPTION_FIELDS)
CHOICE_WORDS = sorted(set(CONTROLLERS + C_HAT_LAWS + READINGS + HYSTERESIS_FORMS + SOLVERS))
FAST = ["--set", "n_save=3", "--set", "max_steps=4000"]   # appended last, so they win
T_SHORT = "0.002"

def fuzz(n: int) -> settings:
    return settings(max_examples=n, derandomize=True, database=None, deadline=None, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture])


# ----------------------------------------------------------------------------------------- running the CLI
def run(argv) -> tuple[int, str, str]:
    """main() in-process: (exit code, stdout, stderr). Any exception but SystemExit is a defect."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
    with contextlib.suppress(hypothesis.errors.InvalidArgument):   # outside a @given test: no statistics
        event(f"exit {code}")
    return code, out.getvalue(), err.getvalue()


def tree(path: Path) -> dict:
    """Every file under ``path`` (hidden ones too) with its content hash."""
    if not path.exists():
        return {}
    if path.is_file():
        return {".": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(path.rglob("*"))}


def assert_clean_error(code, err, names=()):
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ctrljax: error: "), err
    assert "Traceback" not in err
    if names:   # it names what was wrong (a parameter, a section, a path or the flag)
        assert any(n in lines[0] for n in names), (names, lines[0])


# ----------------------------------------------------------------------------------------- strategies
finite = st.one_of(st.sampled_from([0.0, -1.0, 1.0, 0.5, 2.0, 1e-300, 1e300, -1e300, 5.0, 20.0]),
                   st.floats(allow_nan=False, allow_infinity=False, width=64))
numbers = st.one_of(finite, st.sampled_from([math.nan, math.inf, -math.inf]), st.integers(-(10**20), 10**20))


@st.composite
def nested(draw, leaf=numbers):
    """A rectangular nested list (shape drawn), or sometimes a ragged one."""
    shape = draw(st.lists(st.integers(0, 3), min_size=1, max_size=3))

    def build(dims):
        if not dims:
            return draw(leaf)
        return [build(dims[1:]) for _ in range(dims[0])]

    value = build(shape)
    if draw(st.booleans()) and isinstance(value, list) and value:
        value = value + [[draw(leaf)]]   # ragged
    return value


words = st.one_of(st.sampled_from(CHOICE_WORDS + ["magic", "", "paper ", "PAPER"]),
                  st.text(alphabet="abcxyz_-. 01", max_size=6))
values = st.one_of(numbers, st.booleans(), nested(), words, st.dictionaries(st.sampled_from(["a", "low"]), finite, max_size=2))


def toml_rhs(v) -> str:
    """The right-hand side of --set as a user would type it (TOML, or a bare word)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_rhs(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_rhs(x)}" for k, x in v.items()) + "}"
    return v   # a bare word: read as a string


names = st.one_of(st.sampled_from(PARAM_NAMES), st.sampled_from(OPTION_NAMES),
                  st.sampled_from(["gama", "x", "", "1gamma", "gamma gamma", "sigma0", "controller"]))
indices = st.one_of(st.none(),
                    st.lists(st.integers(-1, 4), min_size=0, max_size=4).map(lambda ix: "[" + ",".join(map(str, ix)) + "]"),
                    st.sampled_from(["[a]", "[1,,2]", "[", "[99999999999999999999]", "[1 2]"]))


@st.composite
def assignment(draw, option_values=True):
    """One ``--set`` text; with ``option_values=False`` options only get values that must be refused
    (a valid other solver or tolerance would compile a new vector field, which the simulate test
    cannot afford per example; their valid values are run by the rest of the suite), but for
    ``stall_ratio=0``, which is valid (the stall check off) and so is run like any valid case."""
    name = draw(names)
    if draw(st.integers(0, 20)) == 0:
        return draw(st.text(alphabet="ab=[]1,. ", max_size=10))   # anything at all
    if name in OPTION_FIELDS and not option_values:
        return f"{name}={draw(st.sampled_from(['magic', '-1', 'nan', '0', '[1, 2]', 'true', '1e400']))}"
    if draw(st.booleans()):
        return f"{name}={toml_rhs(draw(plausible(name)))}"
    idx = draw(indices) or ""
    return f"{name}{idx}={toml_rhs(draw(values))}"


@st.composite
def plausible(draw, name):
    """A value of the right kind and shape, so that many cases pass validation and run."""
    if name in OPTION_FIELDS:
        default = getattr(CFG.options, name)
        if isinstance(default, str):
            return draw(st.sampled_from(CHOICE_WORDS))
        if isinstance(default, int):
            return draw(st.integers(1, 5000))
        return draw(st.floats(1e-12, 1e3))
    shape = CFG.params.get(name, np.zeros(())).shape
    if draw(st.booleans()):
        return draw(st.floats(0.05, 5.0))
    return np.asarray(draw(st.lists(st.floats(0.05, 5.0), min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))).reshape(shape).tolist()


def set_args(assignments) -> list[str]:
    return [a for text in assignments for a in ("--set", text)]


def names_in(assignments) -> list[str]:
    out = ["--set"]
    for text in assignments:
        lhs = text.split("=", 1)[0].split("[", 1)[0].strip()
        if lhs:
            out.append(lhs)
    return out


# ----------------------------------------------------------------------------------------- params: --set
@fuzz(300)
@given(st.lists(assignment(), min_size=1, max_size=3))
@example(["gamma=[[1,2]]"])                # was broadcast silently to both subsystems (issue 15)
@example(["rbf_centres=5"])                # a 0-d basis crashed validate with an IndexError
@example(["gamma=true"])                   # a boolean was read as 1.0
@example(["n_save=1e9"])                   # accepted; 1e9 saved states do not fit in memory
@example(["max_steps=1e300"])              # accepted as a 300-digit int
def test_params_set_invariant(assignments):
    code, out, err = run(["params", "--example", EX, *set_args(assignments)])
    if code == 0:
        for name in PARAM_NAMES + OPTION_NAMES:
            assert f"  {name} " in out
        assert err == ""
    else:
        assert_clean_error(code, err, names_in(assignments))


# ----------------------------------------------------------------------------------------- params: --config TOML
sections = st.sampled_from(["options", "solver", "funnel", "gain", "controller", "observer", "rbf", "c_hat",
                            "hysteresis", "initial", "reference", "disturbance", "plant", "nonsense"])
doc_values = st.one_of(values, st.lists(st.sampled_from(["paper", "x"]), max_size=2))


@st.composite
def config_doc(draw):
    doc = {}
    for _ in range(draw(st.integers(0, 4))):
        keys = st.one_of(st.sampled_from(PARAM_NAMES + OPTION_NAMES), st.sampled_from(["nope", "example", "W"]))
        if draw(st.booleans()):
            doc[draw(sections)] = draw(st.dictionaries(keys, doc_values, max_size=3))
        else:
            doc[draw(keys)] = draw(doc_values)
    return doc


@st.composite
def config_text(draw):
    kind = draw(st.integers(0, 9))
    if kind == 0:
        return draw(st.binary(max_size=40)).decode("latin-1")
    if kind == 1:
        return draw(st.sampled_from(["[controller\ngamma = 1", "gamma = [1,", "= 3", "[a]\n[a]\n", "x = 1\nx = 2"]))
    return tomli_w.dumps(draw(config_doc()))


@fuzz(200)
@given(config_text())
@example("\udcff")                                  # undecodable bytes: a UnicodeDecodeError traceback
@example(tomli_w.dumps({"options": {"controller": ["paper"]}}))
def test_params_config_invariant(tmp_path, text):
    path = tmp_path / "cfg.toml"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    code, out, err = run(["params", "--example", EX, "--config", path])
    if code == 0:
        assert "  gamma " in out and err == ""
    else:
        assert_clean_error(code, err, ["--config", "cfg.toml", "[", "="] + PARAM_NAMES + OPTION_NAMES)


def test_config_that_is_a_folder(tmp_path):
    code, _, err = run(["params", "--example", EX, "--config", tmp_path])
    assert_clean_error(code, err, ["--config"])


# ----------------------------------------------------------------------------------------- simulate
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished simulate result folder (the compile every simulate example reuses)."""
    out = tmp_path_factory.mktemp("finished") / "run"
    code, _, err = run(["simulate", "--example", EX, "--t1", T_SHORT, *FAST, "--out", out])
    assert code == 0, err
    return out


def assert_simulate_output(out: Path, n_save=3):
    data = np.load(out / "trajectory.npz")
    assert data["t"].shape == (n_save,) and data["y"].shape[0] == n_save
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] in ("ok", "funnel_violated", "non_finite", "diverged", "max_steps", "solver_error")
    pngs = sorted(out.glob("*.png"))
    assert pngs and all(p.stat().st_size > 0 for p in pngs)
    assert not [p for p in out.rglob(".*")], "temporary files left in the output"


@fuzz(60)
@given(st.lists(assignment(option_values=False), min_size=1, max_size=2), st.booleans())
@example(["x0[1,1]=0.9"], False)           # |e(0)| >= mu0: refused before anything is written
def test_simulate_set_invariant(finished, tmp_path_factory, assignments, over_finished):
    base = tmp_path_factory.mktemp("sim")
    out = base / "run"
    if over_finished:
        shutil.copytree(finished, out)
    before = tree(base)
    code, _, err = run(["simulate", "--example", EX, "--t1", T_SHORT, *set_args(assignments), *FAST, "--out", out])
    if code == 0:
        assert_simulate_output(out)
        assert sorted(p.name for p in base.iterdir()) == ["run"]
    else:
        assert_clean_error(code, err, names_in(assignments))
        assert tree(base) == before


@fuzz(60)
@given(st.lists(assignment(), min_size=1, max_size=2), st.booleans())
def test_feasibility_set_invariant(tmp_path_factory, assignments, with_out):
    base = tmp_path_factory.mktemp("feas")
    out = base / "feas"
    code, stdout, err = run(["feasibility", "--example", EX, "--t1", "0.05", *set_args(assignments),
                             *(["--out", out] if with_out else [])])
    if code == 0:
        assert stdout.startswith(f"reference feasibility for {EX}")
        if with_out:
            report = json.loads((out / "feasibility.json").read_text())
            assert isinstance(report["trackable"], bool) and (out / "feasibility.png").stat().st_size > 0
            assert sorted(p.name for p in base.iterdir()) == ["feas"]
    else:
        assert_clean_error(code, err, names_in(assignments))
        assert list(base.iterdir()) == []


@pytest.fixture
def out_paths(tmp_path, finished):
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me\n")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me too\n")
    earlier = tmp_path / "earlier"
    shutil.copytree(finished, earlier)
    return {
        "unwritable": (Path("/proc/ctrljax-nonexistent/x"), 2),
        "a file": (a_file, 2),
        "below a file": (a_file / "x", 2),
        "a foreign non-empty folder": (foreign, 2),
        "an earlier result": (earlier, 0),   # replaced whole
        "new nested": (tmp_path / "new" / "deeper" / "run", 0),
    }


@pytest.mark.parametrize("which", ["unwritable", "a file", "below a file", "a foreign non-empty folder", "an earlier result", "new nested"])
def test_simulate_out_paths(out_paths, tmp_path, which):
    out, want = out_paths[which]
    before = tree(tmp_path)
    code, _, err = run(["simulate", "--example", EX, "--t1", T_SHORT, *FAST, "--out", out])
    assert code == want, err
    if code == 0:
        assert_simulate_output(out)
        assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]
    else:
        assert_clean_error(code, err, ["--out"])
        assert tree(tmp_path) == before


@pytest.mark.parametrize("which", ["unwritable", "a file", "below a file"])
def test_sweep_and_tune_out_paths(out_paths, tmp_path, which):
    out, _ = out_paths[which]
    sweep_toml, tune_toml = tmp_path / "sweep.toml", tmp_path / "tune.toml"
    sweep_toml.write_text(tomli_w.dumps(SWEEP_BASE))
    tune_toml.write_text(tomli_w.dumps(TUNE_BASE))
    before = tree(tmp_path)
    for argv in (["sweep", sweep_toml, "--no-progress", "--no-plots"], ["tune", tune_toml, "--no-progress", "--no-baseline"]):
        code, _, err = run([*argv, "--out", out])
        assert_clean_error(code, err, ["--out", str(out)])
        assert tree(tmp_path) == before


def test_injected_write_error_leaves_nothing(tmp_path, finished, monkeypatch):
    """A full disk while writing trajectory.npz: exit 2, one line, --out untouched."""
    import errno

    import ctrljax.io as cio

    real = cio.atomic_write_bytes

    def full_disk(path, data):
        if str(path).endswith("trajectory.npz"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(cio, "atomic_write_bytes", full_disk)
    out = tmp_path / "earlier"
    shutil.copytree(finished, out)
    before = tree(tmp_path)
    code, _, err = run(["simulate", "--example", EX, "--t1", T_SHORT, *FAST, "--out", out])
    assert_clean_error(code, err, ["--out"])
    assert "No space left on device" in err
    assert tree(tmp_path) == before


# ----------------------------------------------------------------------------------------- sweep / tune documents
SWEEP_BASE = {
    "sweep": {"example": EX, "seed": 0, "samples": 2, "chunk": 2, "trajectories": True, "trajectory_points": 3},
    "set": {"t1": 0.002, "n_save": 3, "max_steps": 4000},
    "axes": {"x0[1,1]": {"kind": "uniform", "low": 0.19, "high": 0.21}},
}
TUNE_BASE = {
    "tune": {"example": EX, "t1": 0.002, "n_save": 3, "iterations": 1, "validate_every": 1, "cma_evaluations": 0},
    "trainable": {"gamma": {"lower": 0.1, "upper": 20.0}},
    "objective": {"ISE_normalised": 1.0},
    "scenarios": {"include_nominal": True, "n_train": 0, "n_val": 1, "seed": 0},
}
SWEEP_OPTIONS = load_sweep(SWEEP_BASE).base.options
PROTECTED = {("set", "t1"), ("set", "n_save"), ("set", "max_steps"), ("tune", "t1"), ("tune", "n_save")}


@st.composite
def mutated(draw, base: dict, extra_keys: list[str]):
    """``base`` with 1-3 edits: delete a key or section, set a key to a fuzzed value, add an unknown key
    or section, or an axis / trainable with an empty range or inverted bounds."""
    doc = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 3))):
        sec = draw(st.sampled_from(sorted(doc) + ["bogus"]))
        op = draw(st.sampled_from(["delete", "set", "set", "add", "add", "range", "retype"]))
        if op == "retype" or sec not in doc:   # a section that is not a table, or a new one
            doc[sec] = draw(st.one_of(values, st.dictionaries(st.sampled_from(extra_keys), values, max_size=2)))
            continue
        table = doc[sec]
        if not isinstance(table, dict):
            doc[sec] = draw(values)
            continue
        keys = sorted(table)
        if op == "delete" and keys:
            key = draw(st.sampled_from(keys + ["<section>"]))
            if key == "<section>":
                del doc[sec]
            elif (sec, key) not in PROTECTED:
                del table[key]
        elif op == "set" and keys:
            key = draw(st.sampled_from(keys))
            if (sec, key) in PROTECTED:
                continue
            if isinstance(table[key], dict) and draw(st.booleans()):
                sub = draw(st.sampled_from(sorted(table[key]) + ["kind", "values", "num", "lower", "upper", "init"]))
                table[key][sub] = draw(st.one_of(values, st.sampled_from(["grid", "list", "uniform", "normal", "lhs"])))
            else:
                table[key] = draw(st.one_of(values, st.just(draw(st.integers(-2, 3)))))
        elif op == "add":
            table[draw(st.sampled_from(extra_keys))] = draw(values)
        else:   # empty ranges and inverted bounds
            lo = draw(finite)
            hi = draw(st.sampled_from([lo, lo - 1.0, lo * 0.5]))
            if sec == "axes":
                table[draw(st.sampled_from(["x0[1,1]", "gamma", "rho[2]", "c[1]"]))] = draw(st.sampled_from([
                    {"kind": "uniform", "low": lo, "high": hi}, {"kind": "grid", "values": []},
                    {"kind": "grid", "start": lo, "stop": hi, "num": 0}, {"kind": "list", "values": []},
                    {"kind": "normal", "mean": lo, "std": -abs(hi)}, {"kind": "lhs", "low": hi, "high": lo}]))
            elif sec == "trainable":
                table[draw(st.sampled_from(["gamma", "tau", "varpi", "l"]))] = {"lower": max(lo, hi), "upper": min(lo, hi)}
            else:
                table[draw(st.sampled_from(keys or extra_keys))] = draw(st.sampled_from([[], {}, -1, 0]))
    return doc


def _toml(doc) -> str:
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):   # a non-table top level, say: a TOML a user could not write either
        return "\n".join(f"{k} = {toml_rhs(v)}" for k, v in doc.items() if not isinstance(v, dict))


MAX_RUN = 6


@pytest.fixture(scope="module")
def sweep_compiled(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep-base") / "sweep.toml"
    path.write_text(tomli_w.dumps(SWEEP_BASE))
    code, _, err = run(["sweep", path, "--out", path.parent / "out", "--no-progress", "--no-plots"])
    assert code == 0, err


@fuzz(80)
@given(mutated(SWEEP_BASE, sorted(SWEEP_KEYS) + ["nope", "x0[1,1]", "gamma", "kind", "t1", "solver"]))
def test_sweep_document_invariant(sweep_compiled, tmp_path_factory, doc):
    base = tmp_path_factory.mktemp("sweep")
    path = base / "sweep.toml"
    path.write_text(_toml(doc))
    out = base / "out"
    try:
        spec = load_sweep(path)
    except ParameterError:
        spec = None
    if spec is not None and (spec.n_runs > MAX_RUN or spec.base.options != SWEEP_OPTIONS):
        # valid, but more runs (or another compile) than this test affords per example
        event("valid, not run here")
        return
    code, _, err = run(["sweep", path, "--out", out, "--no-progress", "--no-plots"])
    assert (code == 0) == (spec is not None), err
    if code == 0:
        import xarray as xr

        with xr.open_dataset(out / "results.nc") as ds:
            n = ds.sizes["run"]
            assert n >= 1 and ds["status"].shape == (n,)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["n_runs"] == n
        assert not [p for p in out.rglob(".*")]
    else:
        assert_clean_error(code, err)
        assert not out.exists()


@fuzz(80)
@given(mutated(TUNE_BASE, sorted(TUNE_KEYS | SCENARIO_KEYS | set(WEIGHT_DEFAULTS) | set(OBJECTIVE_DEFAULTS) | set(TRAINABLE)) + ["nope"]))
def test_tune_document_invariant(tmp_path_factory, monkeypatch, doc):
    """Validation only: a document that validates is stopped where the first solve would be compiled
    (a sentinel in place of the objective), and must have written nothing but the empty folder.
    Complete tuning runs and their outputs are tested in tests/test_tune.py."""
    import ctrljax.tuning.run as tune_run

    class Validated(Exception):
        pass

    def sentinel(*_a, **_k):
        raise Validated

    monkeypatch.setattr(tune_run, "Problem", sentinel)
    base = tmp_path_factory.mktemp("tune")
    path = base / "tune.toml"
    path.write_text(_toml(doc))
    out = base / "out"
    try:
        code, _, err = run(["tune", path, "--out", out, "--no-progress"])
    except Validated:
        event("validated")
        assert not out.exists() or not any(out.iterdir())
        return
    assert_clean_error(code, err)
    assert not out.exists()
