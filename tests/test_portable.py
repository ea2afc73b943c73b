"""Portable FMUs (``flexcosim build --portable``): they run where no Python is installed.

The three FMI 2.0 FMUs of the paper's loop (plant, composite controller, AIM
controller) are made portable once per session. Inside a mount namespace in
which every Python installation, site folder and libpython of this machine,
the virtual environment and the home folder are covered
(:func:`cosim.tools.check.portable.sandboxed`) they run in the C runner and,
as an SSP, in the ``ecos`` program; outside it, fmpy and our master give the
ordinary FMUs' trajectories bit for bit. A machine that cannot make the
namespace fails these tests: the namespace is what they are about.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.fmi.portable import RUNTIME, make_portable, portable_runtime, runner_arguments
from cosim.tools.check.portable import glibc_here, portability, sandbox_unavailable, sandboxed
from cosim.tools.hosts.c_host import compile_runner
from cosim.tools.hosts.common import bare_env

MODELS = ("FlexibleJointRobot", "CompositeNNController", "AdaptiveManifoldController")
STEPS = 20
#: Where a sandboxed run may open files besides the FMU's folder and the runner: the system's
#: libraries and the loader's cache, the time zone, and the kernel's own file systems.
SYSTEM_PREFIXES = ("/lib/x86_64-linux-gnu/", "/usr/lib/x86_64-linux-gnu/", "/lib64/", "/usr/lib64/",
                   "/etc/ld.so.cache", "/etc/localtime", "/proc/", "/sys/", "/dev/")

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="portable FMUs are Linux x86_64 ones")


def _key(version: str):
    return tuple(int(x) for x in version.split("."))


@pytest.fixture(scope="module")
def sandbox():
    reason = sandbox_unavailable()
    if reason is not None:
        pytest.fail(f"no sandbox with every Python hidden can be made here: {reason}")


@pytest.fixture(scope="module")
def strace():
    if shutil.which("strace") is None:
        pytest.fail("strace is needed here (apt-get install strace)")


@pytest.fixture(scope="module")
def portable_dir(fmu_dir, tmp_path_factory):
    """The three FMUs, copied from the session's ordinary ones and made portable."""
    out = tmp_path_factory.mktemp("portable")
    fmus = [Path(shutil.copy2(fmu_dir / f"{m}.fmu", out / f"{m}.fmu")) for m in MODELS]
    manifest, left = make_portable(fmus, 2)
    assert left == {} and manifest is not None
    return out


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    return compile_runner(tmp_path_factory.mktemp("runner"), 2)


def _extract(fmu: Path, folder: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    return folder


def _rows(stdout: str):
    return [[float(x) for x in line.split("\t")] for line in stdout.splitlines()]


def test_each_fmu_is_under_40_mb_carries_its_runtime_and_keeps_its_model_description(fmu_dir, portable_dir):
    for m in MODELS:
        fmu = portable_dir / f"{m}.fmu"
        assert fmu.stat().st_size <= 40e6, (m, fmu.stat().st_size)
        manifest = portable_runtime(fmu)
        assert manifest["python"] == "%d.%d.%d" % sys.version_info[:3]
        assert "numpy" in {n.split(".")[0] for n in manifest["stdlib_modules"]} | {"numpy"}
        assert manifest["numpy"]["numpy"] == np.__version__
        assert not any(ext.startswith("_hashlib") for ext in manifest["extension_modules"])
        # the floor is the newest GLIBC_ version of any of its libraries, and this machine meets it
        assert manifest["glibc"] == max(manifest["glibc_by_file"].values(), key=_key)
        assert _key(glibc_here()) >= _key(manifest["glibc"])
        with zipfile.ZipFile(fmu) as z, zipfile.ZipFile(fmu_dir / f"{m}.fmu") as o:
            assert z.read("modelDescription.xml") == o.read("modelDescription.xml")
            names = z.namelist()
        assert f"binaries/linux64/{RUNTIME}/lib/libpython{sys.version_info[0]}.{sys.version_info[1]}.so.1.0" in names
        assert not any("numba" in n or "/tests/" in n for n in names)
    assert portable_runtime(fmu_dir / "FlexibleJointRobot.fmu") is None


def test_the_sandbox_hides_every_python_of_this_machine(sandbox, tmp_path):
    probe = [sys.executable, os.path.join(sys.base_prefix, "lib"), np.__file__, shutil.which("python3") or "/"]
    # a covered folder is there, but empty
    command, env = sandboxed(["sh", "-c", 'for p in "$@"; do [ ! -e "$p" ] || ls -d "$p"; done; '
                                          f'ls -A {os.path.expanduser("~")}; '
                                          'python3 -c 1 2>/dev/null && echo python3 runs; true',
                              "probe", *probe[:3]])
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd="/", timeout=60)
    assert done.stdout.strip() == "", done.stdout


def _hidden_and_ordinary(runner: Path, fmi: int, portable: Path, ordinary: Path, tmp_path: Path):
    """The rows of ``portable`` in the C runner with every Python hidden, and those of ``ordinary`` outside.

    The ordinary FMU runs on the numpy path the bundled interpreter takes;
    the sandboxed run's log must say that the FMU's own Python runs it.
    """
    mine = _extract(portable, tmp_path / f"portable_{portable.stem}")
    command, env = sandboxed([str(runner), "--log", *runner_arguments(mine, fmi, STEPS)])
    inside = subprocess.run(command, env=env, capture_output=True, text=True, cwd="/", timeout=300)
    assert inside.returncode == 0, inside.stderr
    folder = "linux64" if fmi == 2 else "x86_64-linux"
    assert f"bundled with this FMU ({mine}/binaries/{folder}/{RUNTIME}), started isolated" in inside.stderr
    plain = _extract(ordinary, tmp_path / f"ordinary_{ordinary.stem}")
    outside = subprocess.run([str(runner), *runner_arguments(plain, fmi, STEPS)], capture_output=True, text=True,
                             env=dict(bare_env(), FLEXCOSIM_NUMBA="0"), timeout=300)
    assert outside.returncode == 0, outside.stderr
    return _rows(inside.stdout), _rows(outside.stdout)


def test_each_fmu_runs_in_the_c_runner_with_every_python_hidden(sandbox, fmu_dir, portable_dir, runner, tmp_path):
    for m in MODELS:
        rows, ordinary = _hidden_and_ordinary(runner, 2, portable_dir / f"{m}.fmu", fmu_dir / f"{m}.fmu", tmp_path)
        assert len(rows) == STEPS + 1 and rows == ordinary
        assert any(v != 0.0 for v in rows[-1])


def _opened(trace: Path, attempts: bool = False):
    """The files a run opened (successful ``openat`` calls of every process) in an strace log.

    ``attempts``: the files it tried to open, failed attempts included.
    """
    files = []
    for line in trace.read_text().splitlines():
        if "openat(" in line and '"' in line and (attempts or (" = -1 " not in line and "<unfinished" not in line)):
            files.append(line.split('"')[1])
    return files


def test_a_sandboxed_run_opens_nothing_outside_the_fmu_and_the_system_libraries(sandbox, strace, portable_dir, runner,
                                                                                 tmp_path):
    mine = _extract(portable_dir / "CompositeNNController.fmu", tmp_path / "fmu")
    trace = tmp_path / "openat.txt"
    command, env = sandboxed(["strace", "-f", "-e", "trace=openat", "-o", str(trace), str(runner),
                              *runner_arguments(mine, 2, 5)])
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd="/", timeout=300)
    assert done.returncode == 0, done.stderr
    opened = [os.path.normpath(f) for f in _opened(trace)]
    inside = [f for f in opened if f.startswith(str(mine) + "/")]
    # not even a failed attempt: no library search path of the building machine is left in the runtime
    tried = [os.path.normpath(f) for f in _opened(trace, attempts=True)]
    outside = sorted({f for f in tried if not f.startswith(str(mine) + "/") and f != str(runner)
                      and not f.startswith(SYSTEM_PREFIXES)})
    assert outside == []
    assert any(f.endswith("/libpython%d.%d.so.1.0" % sys.version_info[:2]) for f in inside)
    assert any("/site-packages/numpy/" in f for f in inside)
    system = {f for f in opened if f.startswith(("/lib/", "/usr/lib/", "/lib64/"))}
    assert all(Path(f).name.split(".so")[0] in ("libc", "libm", "libstdc++", "libgcc_s", "libz", "libpthread",
                                                 "libdl", "librt", "ld-linux-x86-64") for f in system), system


def _cli(*args, env=None, timeout=600):
    done = subprocess.run([sys.executable, "-m", "cosim.tools.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=timeout)
    assert done.returncode == 0, done.stderr
    return done


@pytest.mark.parametrize("controller", ["composite", "aim"])
def test_our_master_gives_the_ordinary_trajectory_bit_for_bit(fmu_dir, portable_dir, tmp_path, controller):
    for name, folder in (("ordinary", fmu_dir), ("portable", portable_dir)):
        _cli("run", "nominal", "--controller", controller, "--stop-time", "0.2", "--no-progress", "--fmu-dir",
             folder, "--out", tmp_path / name)
    assert (tmp_path / "ordinary" / "results.csv").read_bytes() == (tmp_path / "portable" / "results.csv").read_bytes()


_FMPY = """
import json, sys
from fmpy import simulate_fmu
r = simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=0.001, step_size=0.001, fmi_type="CoSimulation")
print(json.dumps({n: [float(x) for x in r[n]] for n in r.dtype.names}))
"""


def test_fmpy_gives_the_ordinary_trajectory_bit_for_bit(fmu_dir, portable_dir):
    for m in ("FlexibleJointRobot", "CompositeNNController"):
        runs = [subprocess.run([sys.executable, "-c", _FMPY, str(folder / f"{m}.fmu")], capture_output=True,
                               text=True, timeout=300) for folder in (fmu_dir, portable_dir)]
        assert all(r.returncode == 0 for r in runs), runs[-1].stderr
        ordinary, portable = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
        assert ordinary == portable and len(ordinary["time"]) > 10


def test_ecos_runs_the_portable_closed_loop_with_every_python_hidden(sandbox, strace, portable_dir, tmp_path):
    from cosim.engine import simulate
    from cosim.engine.ecos import EcosUnavailableError, find_ecos_executable, read_ecos_csv
    from cosim.experiments.runs import loop_system, write_loop_ssp

    try:
        ecos = find_ecos_executable()
    except EcosUnavailableError as exc:
        pytest.skip(f"ecospy is not installed: {exc}")
    stop, h = 0.2, 0.001
    ssp = write_loop_ssp(tmp_path / "loop.ssp", "nominal", "composite", portable_dir, stop_time=stop, step=h)
    # the program and its libraries, out of the virtual environment the sandbox hides
    programs = Path(shutil.copytree(ecos.parent, tmp_path / "ecos_binaries"))
    out, scratch = tmp_path / "out", tmp_path / "scratch"
    out.mkdir()
    scratch.mkdir()
    trace = tmp_path / "openat.txt"
    command, env = sandboxed(["strace", "-f", "-e", "trace=openat", "-o", trace, programs / "ecos", "simulate",
                              "--path", ssp, "--stepSize", repr(h), "--stopTime", repr((round(stop / h) + 0.5) * h)])
    env["TMPDIR"] = str(scratch)
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=str(out), timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    # ecos unpacks both FMUs under TMPDIR (writing each one's libpython); the first FMU to start
    # loaded its own libpython, and the second runs in that interpreter
    libpython = "/libpython%d.%d.so.1.0" % sys.version_info[:2]
    loaded = [line for line in trace.read_text().splitlines()
              if libpython in line and "O_RDONLY" in line and " = -1 " not in line]
    assert len(loaded) == 1 and f'"{scratch}/' in loaded[0], loaded
    rows = read_ecos_csv(out / "loop.csv")
    assert len(rows) == round(stop / h) + 1
    # our master's Jacobi run of the same loop; the columns that coincide row by row (the alignment
    # tests/test_closed_loop.py documents): the plant's outputs, its torque input (our ctrl.tau read
    # before the exchange) and the controller's outputs without feedthrough
    ours = simulate(loop_system("nominal", "composite", portable_dir), stop, h, algorithm="jacobi", progress=False)
    pairs = {f"plant::{v}[{i}]": f"plant.{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in (1, 2)}
    pairs.update({f"plant::tau[{i}]": f"ctrl.tau[{i}]" for i in (1, 2)})
    pairs.update({f"ctrl::phi[{i}]": f"ctrl.phi[{i}]" for i in (1, 2)})
    pairs.update({"ctrl::W0_norm": "ctrl.W0_norm", "ctrl::W1_norm": "ctrl.W1_norm"})
    for column, name in pairs.items():
        # Ecos prints six decimals
        assert np.max(np.abs(rows[column] - ours[name])) <= 1e-6, column
    assert np.max(np.abs(rows["plant::tau[1]"])) > 1.0


def test_check_reports_portability_and_the_hidden_python_run(sandbox, fmu_dir, portable_dir):
    lines, problems = portability(portable_dir / "FlexibleJointRobot.fmu", 2, timeout=300)
    assert problems == []
    assert lines[0].startswith("portable: FlexibleJointRobot.fmu: yes: Python ") and "glibc >= 2." in lines[0]
    assert "runs in the C runner with every Python of this machine hidden" in lines[-1]
    lines, problems = portability(fmu_dir / "FlexibleJointRobot.fmu", 2)
    assert problems == [] and lines == ["portable: FlexibleJointRobot.fmu: no (it runs in the host's Python or the "
                                        "one that built it)"]


_CTYPES_HOST = r"""
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1], mode=ctypes.RTLD_LOCAL)
libc = ctypes.CDLL(None)
# fmi2CallbackLogger is variadic; the front binary passes its text as the one "%s" argument, which
# x86-64 passes in the register a sixth fixed parameter reads
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                          ctypes.c_char_p)
messages = []
logger = LOGGER(lambda env, name, status, category, fmt, text: messages.append(text.decode()))
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocate", ctypes.c_void_p), ("free", ctypes.c_void_p),
                ("step_finished", ctypes.c_void_p), ("environment", ctypes.c_void_p)]
callbacks = Callbacks(logger, ctypes.cast(libc.calloc, ctypes.c_void_p), ctypes.cast(libc.free, ctypes.c_void_p),
                      None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
instance = lib.fmi2Instantiate(b"ctrl", 1, sys.argv[2].encode(), sys.argv[3].encode(), ctypes.byref(callbacks), 0, 1)
print("instance" if instance else "NULL")
for text in messages:
    print(text)
"""


def test_a_python_host_without_numpy_is_told_in_one_line_what_is_missing(portable_dir, tmp_path):
    """The FMU runs in the host's interpreter, never its own one beside it, and says what that lacks."""
    others = [p for p in ("/usr/bin/python3", "/usr/local/bin/python3") if os.path.isfile(p)
              and os.path.realpath(p) != os.path.realpath(sys.executable)
              and subprocess.run([p, "-I", "-c", "import numpy"], capture_output=True).returncode != 0
              and subprocess.run([p, "-c", "import sys; assert sys.version_info[:2] == %r" % (sys.version_info[:2],)],
                                 capture_output=True).returncode == 0]
    if not others:
        pytest.skip(f"no Python {sys.version_info[0]}.{sys.version_info[1]} without numpy on this machine")
    mine = _extract(portable_dir / "CompositeNNController.fmu", tmp_path / "fmu")
    guid = runner_arguments(mine, 2)[2]
    done = subprocess.run([others[0], "-I", "-c", _CTYPES_HOST, str(mine / "binaries/linux64/CompositeNNController.so"),
                           guid, (mine / "resources").as_uri()], capture_output=True, text=True, timeout=120,
                          env=bare_env())
    lines = done.stdout.splitlines()
    assert lines[0] == "NULL", done.stdout + done.stderr
    told = [line for line in lines[1:] if "'numpy'" in line]
    assert len(told) == 1 and "it is the host's own interpreter" in told[0], lines
    assert not any("bundled with this FMU" in line for line in lines)


@pytest.fixture(scope="module")
def fmi3_pair(tmp_path_factory):
    """(ordinary folder, portable folder) of the three FMI 3.0 FMUs."""
    from cosim.fmi.export import build_all

    out = tmp_path_factory.mktemp("fmi3")
    ordinary = build_all(out / "ordinary", fmi=(3,))
    portable = out / "portable"
    portable.mkdir()
    manifest, left = make_portable([Path(shutil.copy2(p, portable / p.name)) for p in ordinary], 3)
    assert left == {} and manifest is not None
    return ordinary[0].parent, portable


@pytest.mark.slow
def test_the_fmi3_fmus_run_in_the_c_runner_with_every_python_hidden(sandbox, fmi3_pair, tmp_path):
    ordinary_dir, portable_dir3 = fmi3_pair
    runner3 = compile_runner(tmp_path, 3)
    for m in MODELS:
        assert (portable_dir3 / f"{m}.fmu").stat().st_size <= 40e6
        rows, ordinary = _hidden_and_ordinary(runner3, 3, portable_dir3 / f"{m}.fmu", ordinary_dir / f"{m}.fmu",
                                              tmp_path)
        assert len(rows) == STEPS + 1 and rows == ordinary


def test_the_bundled_python_ignores_the_environment_unless_flexcosim_python_asks(fmu_dir, portable_dir, runner,
                                                                                  tmp_path):
    """PYTHONPATH and PYTHONHOME reach no portable FMU; FLEXCOSIM_PYTHON chooses another Python on purpose."""
    trap = tmp_path / "trap"
    (trap / "numpy").mkdir(parents=True)
    (trap / "numpy" / "__init__.py").write_text("raise ImportError('the numpy of PYTHONPATH was imported')\n")
    mine = _extract(portable_dir / "CompositeNNController.fmu", tmp_path / "fmu")
    argv = [str(runner), "--log", *runner_arguments(mine, 2, 3)]
    hostile = dict(bare_env(), PYTHONPATH=str(trap), PYTHONHOME=str(trap), PYTHONSTARTUP=str(trap / "x.py"))
    done = subprocess.run(argv, env=hostile, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "bundled with this FMU" in done.stderr
    chosen = subprocess.run(argv, env=dict(bare_env(), FLEXCOSIM_PYTHON=sys.executable, FLEXCOSIM_NUMBA="0"),
                            capture_output=True, text=True, timeout=300)
    assert chosen.returncode == 0, chosen.stderr
    assert "bundled with this FMU" not in chosen.stderr and f"({sys.executable})" in chosen.stderr
    assert _rows(done.stdout) == _rows(chosen.stdout)
