"""The built wheel works on its own: built from the tree, installed (not editable) into a fresh venv.

The checkout is installed editable for development, so every other test would still pass if the
wheel forgot a subpackage, a template or an SQL file, or if a module found its data through a path
that only exists in the checkout. These tests build the wheel, install it with its declared
dependencies into a new venv and drive the installed ``wavebench`` from a directory outside the
checkout, with no ``PYTHONPATH``, so that every import and every data file can only come from the
wheel.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
#: Import package -> folder of the checkout (``wavebench.sim`` -> ``sim``).
PACKAGE_DIR: dict[str, str] = SETUPTOOLS["package-dir"]
SCENARIO = "ring-22-v1"
#: Files of the checkout a wheel build reads besides the package folders, when present.
BUILD_INPUTS = ("pyproject.toml", "setup.py", "setup.cfg", "MANIFEST.in", PYPROJECT["project"].get("readme", ""))
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", "*.egg-info", ".*")

# The subprocesses below are bounded by these; together they stay well inside the test timeout.
BUILD_TIMEOUT_S = 240
COMMAND_TIMEOUT_S = 120
SERVER_START_S = 60
SERVER_STOP_S = 30


def _uv() -> str:
    """The uv next to the test interpreter (``make setup`` installs it there), else the one on PATH."""
    beside = Path(sys.executable).with_name("uv")
    found = str(beside) if beside.is_file() else shutil.which("uv")
    assert found, "uv is needed to build and install the wheel (make setup installs it into .venv)"
    return found


def _clean_env(path_first: Path | None = None) -> dict[str, str]:
    """os.environ without anything that could point Python at the checkout or another environment."""
    env = {
        k: v for k, v in os.environ.items()
        if not (k.startswith(("PYTHON", "WAVEBENCH_")) or k in ("VIRTUAL_ENV", "CONDA_PREFIX", "UV_PYTHON"))
    }
    env["PYTHONNOUSERSITE"] = "1"  # no ~/.local site-packages either
    env["LIBSUMO_AS_TRACI"] = "quiet"
    if path_first is not None:
        env["PATH"] = f"{path_first}{os.pathsep}{env.get('PATH', '')}"
    return env


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str], timeout: float = COMMAND_TIMEOUT_S) -> str:
    """Run ``cmd``; its stdout, or a failure showing the command and both streams."""
    try:
        done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{' '.join(cmd)} took more than {timeout} s\nstdout:\n{exc.stdout}\nstderr:\n{exc.stderr}")
    assert done.returncode == 0, (f"{' '.join(cmd)} exited {done.returncode}\n"
                                  f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}")
    return done.stdout



@dataclass(frozen=True)
class Venv:
    """A fresh venv with the wheel installed.

    Attributes:
        root: the venv.
        work: an empty directory outside the checkout, the cwd of every command.
        env: environment of every command (no PYTHONPATH, the venv's bin first on PATH).
    """

    root: Path
    work: Path
    env: dict[str, str]

    @property
    def python(self) -> str:
        return str(self.root / "bin" / "python")

    @property
    def wavebench(self) -> str:
        return str(self.root / "bin" / "wavebench")

    def run(self, *args: str, timeout: float = COMMAND_TIMEOUT_S) -> str:
        return _run(list(args), cwd=self.work, env=self.env, timeout=timeout)


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory) -> Path:
    """A copy of what a wheel build reads from the checkout: pyproject, readme, the mapped folders.

    Built from a copy, not in place: setuptools writes ``build/`` and ``*.egg-info`` into the source
    tree (shared with other work here), and it reuses ``build/lib``, so a file deleted from the tree
    could still be shipped from a stale earlier build.
    """
    src = tmp_path_factory.mktemp("src")
    for name in BUILD_INPUTS:
        if name and (REPO / name).is_file():
            shutil.copy2(REPO / name, src / name)
    for folder in sorted(set(PACKAGE_DIR.values())):
        assert (REPO / folder).is_dir(), f"pyproject maps a package to {folder}/, which does not exist"
        shutil.copytree(REPO / folder, src / folder, ignore=IGNORED)
    return src


@pytest.fixture(scope="module")
def wheel(snapshot: Path, tmp_path_factory) -> Path:
    """The wheel built from :func:`snapshot` by ``uv build`` (isolated build env, setuptools>=70)."""
    dist = tmp_path_factory.mktemp("dist")
    _run([_uv(), "build", "--wheel", "--no-progress", "--out-dir", str(dist), str(snapshot)],
         cwd=dist, env=_clean_env(), timeout=BUILD_TIMEOUT_S)
    built = sorted(dist.glob("wavebench-*.whl"))
    assert len(built) == 1, f"expected one wheel in {dist}, found {[p.name for p in dist.iterdir()]}"
    return built[0]


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory) -> Venv:
    """A new venv (no system site-packages) with the wheel and its declared dependencies, pinned to
    requirements/dev.lock. The lock constrains versions only: what gets installed is what the wheel's
    metadata asks for, so a dependency missing from pyproject shows up here. uv installs from its
    cache, which ``make setup`` filled, in a few seconds."""
    base = tmp_path_factory.mktemp("venv")
    root, work = base / "venv", base / "work"
    work.mkdir()
    env = _clean_env()
    _run([_uv(), "venv", "--quiet", "--python", sys.executable, str(root)], cwd=work, env=env)
    _run([_uv(), "pip", "install", "--quiet", "--python", str(root / "bin" / "python"),
          str(wheel), "--constraint", str(REPO / "requirements" / "dev.lock")],
         cwd=work, env=env, timeout=BUILD_TIMEOUT_S)
    return Venv(root=root, work=work, env=_clean_env(path_first=root / "bin"))


# -- the wheel's contents ------------------------------------------------------------------------

def _wheel_names(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as zf:
        return set(zf.namelist())


def test_wheel_ships_the_package_data(wheel: Path, snapshot: Path):
    names = _wheel_names(wheel)
    kinds = {
        "SQL files under wavebench/sql/": r"wavebench/sql/(.+/)?[^/]+\.sql",
        "templates": r"wavebench/web/templates/[^/]+\.html",
        "static files": r"wavebench/web/static/[^/]+",
        "energy data": r"wavebench/energy/data/[^/]+\.json",
    }
    for kind, pattern in kinds.items():
        assert any(re.fullmatch(pattern, n) for n in names), f"the wheel has no {kind} ({pattern})"

    # Every file of the mapped folders ships, at its place under wavebench/: the sources of every
    # subpackage and every data file (an SQL file, template or JSON table left out of package-data
    # would otherwise only be found in the checkout).
    expected = {
        f"{package.replace('.', '/')}/{path.relative_to(snapshot / folder).as_posix()}"
        for package, folder in PACKAGE_DIR.items()
        for path in (snapshot / folder).rglob("*")
        if path.is_file()
    }
    missing = sorted(expected - names)
    assert not missing, f"files of the tree missing from {wheel.name}: {missing}"


def test_wheel_has_one_top_level_package(wheel: Path):
    names = _wheel_names(wheel)
    dist_info = {n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info")}
    assert len(dist_info) == 1, dist_info
    stray = sorted(n for n in names if n.split("/")[0] not in {"wavebench", *dist_info})
    assert not stray, f"files outside the wavebench package: {stray}"
    for folder in ("core", "sim", "energy", "pipeline", "web", "sql"):
        assert not any(n.startswith(f"{folder}/") for n in names), f"top-level {folder}/ in the wheel"
    with zipfile.ZipFile(wheel) as zf:
        (info,) = dist_info
        assert zf.read(f"{info}/top_level.txt").decode().split() == ["wavebench"]
        entry_points = zf.read(f"{info}/entry_points.txt").decode()
    assert re.search(r"^wavebench\s*=\s*wavebench\.cli:main$", entry_points, re.MULTILINE), entry_points


# -- the installed wheel -------------------------------------------------------------------------

@pytest.mark.timeout(600)
def test_installed_wheel_imports_from_its_venv_only(venv: Venv):
    probe = (
        "import importlib, importlib.metadata as md, json, sys\n"
        f"mods = {sorted(PACKAGE_DIR)!r}\n"
        "files = {m: importlib.import_module(m).__file__ for m in mods}\n"
        "direct = md.distribution('wavebench').read_text('direct_url.json')\n"
        "print(json.dumps({'files': files, 'path': sys.path, 'prefix': sys.prefix, 'direct_url': direct}))\n"
    )
    seen = json.loads(venv.run(venv.python, "-c", probe))
    assert Path(seen["prefix"]).resolve() == venv.root.resolve()
    for module, file in seen["files"].items():
        assert Path(file).resolve().is_relative_to(venv.root.resolve()), f"{module} imported from {file}"
    leaks = [p for p in seen["path"] if p and Path(p).resolve().is_relative_to(REPO)]
    assert not leaks, f"the checkout is on the venv's sys.path: {leaks}"
    direct_url = json.loads(seen["direct_url"] or "{}")
    assert not direct_url.get("dir_info", {}).get("editable", False), direct_url


@pytest.mark.timeout(600)
def test_installed_kpis_report_the_fuel_economy(venv: Venv):
    warmup = float(venv.run(venv.python, "-c", "from wavebench.core.scenarios import get_scenario; "
                                                f"print(get_scenario({SCENARIO!r}).warmup)"))
    # a minute of measured time after the warm-up: a run inside the warm-up has no fuel economy
    venv.run(venv.wavebench, "simulate", SCENARIO, "--duration", f"{warmup + 60:g}", "--out", "ring.parquet")
    assert (venv.work / "ring.parquet").stat().st_size > 0
    summary = json.loads(venv.run(venv.wavebench, "kpis", "ring.parquet", "--scenario", SCENARIO, "--json"))

    assert {"scenario_id", "fuel_economy_mpg", "local_fuel_economy_mpg", "percent_infeasible",
            "vehicles_counted", "avg_speed_m_per_s", "vmt_miles", "n_rows", "n_vehicles", "window",
            "query_version", "energy_version"} <= summary.keys()
    assert summary["scenario_id"] == SCENARIO
    assert summary["n_vehicles"] == 22 and summary["vehicles_counted"] == 22
    mpg = summary["fuel_economy_mpg"]["fleet-mix-v1"]
    assert isinstance(mpg, float) and math.isfinite(mpg) and mpg > 0, summary["fuel_economy_mpg"]
    assert summary["window"]["warmup_s"] == warmup


class _Server:
    """``wavebench serve`` of the venv on a free 127.0.0.1 port, output in a log file."""

    def __init__(self, venv: Venv, data: Path, log: Path, port: int) -> None:
        self.url = f"http://127.0.0.1:{port}"
        self.log = log
        with log.open("w") as out:
            self.proc = subprocess.Popen(
                [venv.wavebench, "serve", "--data", str(data), "--port", str(port), "--host", "127.0.0.1",
                 "--log-level", "info"],
                cwd=venv.work, env=venv.env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_healthy(self, client: httpx.Client, deadline: float) -> bool:
        """True once /healthz answers ok; False if the server exited first. Fails at the deadline."""
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                return False
            try:
                response = client.get(f"{self.url}/healthz", timeout=5)
            except httpx.TransportError:  # not listening yet
                time.sleep(0.1)
                continue
            assert response.status_code == 200, response.text
            assert response.json() == {"status": "ok"}
            return True
        pytest.fail(f"wavebench serve did not answer /healthz within {SERVER_START_S} s:\n{self.output()}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                return self.proc.wait(timeout=SERVER_STOP_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=SERVER_STOP_S)
                pytest.fail(f"wavebench serve ignored SIGTERM for {SERVER_STOP_S} s:\n{self.output()}")
        return self.proc.returncode


@pytest.mark.timeout(600)
def test_installed_serve_renders_pages_and_static_files(venv: Venv, pick_port):
    data = venv.work / "data"
    client = httpx.Client(trust_env=False)  # never through a proxy from the environment
    server = None
    deadline = time.monotonic() + SERVER_START_S
    try:
        # The free port can be taken between choosing and binding it; only then try another.
        for attempt in range(3):
            server = _Server(venv, data, venv.work / f"serve-{attempt}.log", pick_port())
            if server.wait_healthy(client, deadline):
                break
            output = server.output()
            assert "address already in use" in output.lower(), f"wavebench serve exited:\n{output}"
        else:
            pytest.fail(f"no free port in 3 attempts:\n{server.output()}")

        assets: set[str] = set()
        for page in ("/", f"/leaderboard/{SCENARIO}"):
            response = client.get(server.url + page, timeout=30)
            assert response.status_code == 200, (page, response.text[:2000])
            assert response.headers["content-type"].startswith("text/html")
            assert "<title>" in response.text and "wavebench" in response.text
            assets |= set(re.findall(r"""["'](/(?:static|vendor)/[^"'?#]+)""", response.text))
        assert "/static/app.css" in assets, assets
        for asset in sorted(assets):  # the packaged static files and the vendored libraries
            response = client.get(server.url + asset, timeout=30)
            assert response.status_code == 200, (asset, response.text[:500])
            assert response.content, asset
        assert server.proc.poll() is None, server.output()
    finally:
        client.close()
        if server is not None:
            server.stop()
    assert "Application shutdown complete" in server.output(), server.output()


# -- the package list ----------------------------------------------------------------------------

def test_packages_list_matches_the_tree():
    """``[tool.setuptools] packages`` names exactly the folders with an ``__init__.py``, so a new
    subpackage cannot be left out of the wheel (an editable install would hide it)."""
    listed = SETUPTOOLS["packages"]
    assert len(listed) == len(set(listed)), f"duplicates in packages: {listed}"
    found: set[str] = set()
    without_init: list[str] = []
    for package, folder in PACKAGE_DIR.items():
        root = REPO / folder
        assert (root / "__init__.py").is_file(), f"{folder}/ (mapped to {package}) has no __init__.py"
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = [d for d in dirnames if d != "__pycache__" and not d.startswith(".")]
            rel = Path(dirpath).relative_to(root)
            dotted = ".".join((package, *rel.parts))
            if "__init__.py" in filenames:
                found.add(dotted)
            elif any(f.endswith(".py") for f in filenames):
                without_init.append(f"{Path(dirpath).relative_to(REPO)}/")
    assert not without_init, f"folders with Python files but no __init__.py (not shipped): {without_init}"
    assert set(listed) == found, (f"in pyproject but not the tree: {sorted(set(listed) - found)}; "
                                  f"in the tree but not pyproject: {sorted(found - set(listed))}")
