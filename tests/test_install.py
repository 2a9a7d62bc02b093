"""Install: declared Python and dependencies agree with the code, the version has one source,
the lock file covers the declared dependencies, and the CLI answers --help/--version without
loading JAX."""

import ast
import re
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]


def _requirements():
    reqs = [Requirement(r) for r in PROJECT["dependencies"]]
    for extra in PROJECT["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra if not r.startswith("ctrljax[")]
    return reqs


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_requires_python_allows_only_versions_the_code_runs_on():
    """tomllib is 3.11+: a package that imports it must not declare an older Python."""
    users = [p.name for p in (ROOT / "ctrljax").rglob("*.py") if "tomllib" in _imported_modules(p)]
    spec = SpecifierSet(PROJECT["requires-python"])
    if users:
        assert not any(spec.contains(f"3.{minor}.99") for minor in range(0, 11)), (PROJECT["requires-python"], users)


def test_version_has_one_source_and_the_cli_prints_it():
    import ctrljax

    assert ctrljax.__version__ == version("ctrljax") == PROJECT["version"]
    out = subprocess.run([sys.executable, "-m", "ctrljax", "--version"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == f"ctrljax {PROJECT['version']}", out


def test_help_loads_neither_jax_nor_the_tools():
    code = (
        "import sys\nfrom ctrljax.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
        "heavy = [m for m in ('jax', 'matplotlib', 'xarray', 'ctrljax.sweep', 'ctrljax.tuning', 'ctrljax.simulate') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "HEAVY []" in out.stdout, out.stdout
    for command in ("simulate", "params", "feasibility", "sweep", "tune"):
        assert command in out.stdout


def test_every_third_party_import_is_declared():
    from importlib.metadata import packages_distributions

    dists = packages_distributions()
    declared = {r.name.lower().replace("_", "-") for r in _requirements()}
    stdlib = set(sys.stdlib_module_names)
    for path in (ROOT / "ctrljax").rglob("*.py"):
        for mod in _imported_modules(path) - stdlib - {"ctrljax"}:
            names = {d.lower().replace("_", "-") for d in dists.get(mod, [mod])}
            assert names & declared or mod == "jaxlib", f"{path.name} imports {mod} ({names}), not in pyproject.toml"


def test_constraints_pin_every_declared_dependency_within_its_range():
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, ver = line.partition("==")
            assert ver, f"constraints.txt: {line!r} is not name==version"
            pins[name.lower().replace("_", "-")] = ver
    assert "ctrljax" not in pins
    for req in _requirements():
        name = req.name.lower().replace("_", "-")
        assert name in pins, f"constraints.txt does not pin {req.name}"
        assert req.specifier.contains(pins[name]), (str(req), pins[name])
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"pip install .*-c constraints\.txt -e '\.\[test\]'", makefile)


def test_tune_without_its_extra_fails_with_the_install_hint(tmp_path):
    """optax/cma/tomli-w are the `tune` extra: without them the rest imports and `ctrljax tune`
    says what to install (one line, exit 2)."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('optax', 'cma', 'tomli_w', 'control'):\n"
        "            raise ImportError(name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import ctrljax, ctrljax.sweep, ctrljax.simulate, ctrljax.tuning\n"
        "from ctrljax.cli import main\n"
        f"main(['tune', {str(ROOT / 'sweeps' / 'tune_ex1_feasible.toml')!r}, '--out', {str(tmp_path / 'o')!r}])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2, out.stderr[-2000:]
    assert out.stderr.strip().splitlines() == ["ctrljax: error: tuning needs the package 'optax', which is not installed; pip install 'ctrljax[tune]'"]
    assert not (tmp_path / "o").exists()
