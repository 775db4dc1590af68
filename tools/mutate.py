"""Mutation testing with mutmut: one module at a time, against its own fast test files only (ours).

    ./dev mutate                                  # every module of MODULES, one after the other
    ./dev mutate components/tracking/rewards.py   # one module (several may be listed)
    ./dev mutate --list                           # the modules and the tests each is run against
    ./dev mutate --survivors MODULE               # re-test the last run's survivors and untested mutants
    ./dev mutate --confirm MODULE                 # each survivor against the module's whole test files
    ./dev mutate --plain MODULE [--only GLOB]     # unrun mutants and timeouts, plain pytest (no forks)

mutmut (https://github.com/boxed/mutmut) reads its settings from pyproject.toml in the folder it runs in,
and those settings name the one module to mutate and the tests to run. So each module gets a scratch copy
of the code, `.mutmut/<module>/` (git-ignored), whose pyproject.toml is the project's plus a
`[tool.mutmut]` section for that module; `shared` there links to the real shared data folder, so tests that
read `../shared/data` from the mutated tree still find it. mutmut then copies the tree into
`.mutmut/<module>/mutants/`, mutates only the named module, and runs, for every mutant, the tests of the
listed files that execute the mutated function.

Output per module: the survivors (`mutmut show <name>` in the scratch folder prints a survivor's diff) and
one line `mutation <module>: killed/total = score %` (timeouts count as killed, as mutmut's own score
does). Scores and the survivors judged equivalent are recorded in docs/TESTING.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRATCH = ROOT / ".mutmut"
PACKAGES = ("components", "params", "pipeline", "tests")

TIMEOUT_MULTIPLIER = 3.0
"""mutmut stops a mutant after this many times its tests' measured time (its default, 15, lets a mutant that
loops forever in rollout.py's step loop run 50 minutes before it counts as killed). Run on a quiet machine:
a mutant slowed down more than this by other processes is reported as a timeout, a false kill."""

TIMEOUT_CONSTANT = 10.0
"""Seconds mutmut adds to a mutant's measured test time before multiplying (its default, 1). The measured
time of a test leaves out the set-up of a module-scoped fixture charged to another test (collect.py's
demonstrations take up to 4 s to record), so a mutant that builds one itself would time out with 1 s:
mutmut's limit is (measured time + TIMEOUT_CONSTANT) x TIMEOUT_MULTIPLIER seconds of wall clock."""

TIMEOUT_CONSTANT_BY_MODULE = {"components/evaluation/online.py": 60.0}
"""Modules whose tests share a module fixture far longer than TIMEOUT_CONSTANT: test_online.py's offline heads
and deployments take 20 s to set up alone on a 2-core EPYC (about 40 s with two mutants at once). This alone
did not end online.py's timeouts (2026-12-24: `OnlineVBLLDecider.decide_batch`'s first mutants still timed
out at 60 s): its raising mutants hang in mutmut's forked runner and fail in a plain pytest, so its
mutants without a verdict go through `run_plain` (`./dev mutate --plain`)."""

MODULES: dict[str, tuple[str, ...]] = {
    "components/tracking/rewards.py": ("tests/components/tracking/test_rewards.py",),
    "components/tracking/kalman.py": ("tests/components/tracking/test_kalman.py",),
    "components/selectors/rules.py": ("tests/components/selectors/test_rules.py",),
    "pipeline/versioning.py": ("tests/pipeline/test_versioning.py",),
    "components/models/favor.py": ("tests/components/models/test_favor.py",),
    "components/models/ddpm.py": ("tests/components/models/test_ddpm.py",),
    "components/tracking/metrics.py": ("tests/components/tracking/test_metrics.py",),
    "pipeline/checks.py": ("tests/pipeline/test_checks.py",),
    "components/reports/checks.py": (
        "tests/components/reports/test_checks.py",
        "tests/pipeline/test_checks.py",
    ),
    "components/artifacts.py": ("tests/components/test_artifacts.py",),
    "components/evaluation/rollout.py": ("tests/components/evaluation/test_rollout.py",),
    "components/data/collect.py": ("tests/components/data/test_collect.py",),
    "components/selectors/vbll.py": (
        "tests/components/selectors/test_vbll.py",
        "tests/components/selectors/test_vbll_closed_form.py",
        "tests/components/selectors/test_vbll_online.py",
    ),
    "components/branching/branching.py": ("tests/components/branching/test_branching.py",),
    "components/evaluation/oracle.py": ("tests/components/evaluation/test_oracle.py",),
    "components/reports/stats.py": ("tests/components/reports/test_stats.py",),
    "components/reports/claims.py": (
        "tests/components/reports/test_claims.py",
        "tests/components/reports/test_stats.py",
    ),
    "components/selectors/base.py": ("tests/components/selectors/test_base.py",),
    "components/selectors/network.py": ("tests/components/selectors/test_network.py",),
    "components/selectors/mlp.py": ("tests/components/selectors/test_baselines.py",),
    "components/selectors/moe.py": ("tests/components/selectors/test_baselines.py",),
    "components/selectors/mc_dropout.py": ("tests/components/selectors/test_baselines.py",),
    "components/selectors/neuralcb.py": ("tests/components/selectors/test_baselines.py",),
    "components/selectors/registry.py": ("tests/components/selectors/test_baselines.py",),
    "components/selectors/training.py": ("tests/components/selectors/test_training.py",),
    "components/selectors/state_features.py": ("tests/components/selectors/test_state_features.py",),
    "components/evaluation/deciders.py": (
        "tests/components/evaluation/test_deciders.py",
        "tests/components/evaluation/test_held.py",
        "tests/components/evaluation/test_sticky.py",
        "tests/components/evaluation/test_rollout.py",
    ),
    "components/selectors/artifact.py": ("tests/components/selectors/test_artifact.py",),
    "components/plan_cache.py": ("tests/components/test_plan_cache.py",),
    "components/evaluation/policy_fidelity.py": ("tests/components/evaluation/test_policy_fidelity.py",),
    "components/evaluation/online.py": ("tests/components/evaluation/test_online.py",),
    "components/evaluation/visited.py": ("tests/components/evaluation/test_visited.py",),
}
"""Module -> its fast test files, smallest modules first (the order of a bare `./dev mutate`)."""

NOT_IN_FORKS: dict[str, tuple[str, ...]] = {
    "components/data/collect.py": (
        "tests/components/data/test_collect.py::test_dask_workers_give_the_same_dataset",
    ),
}
"""Tests left out of mutmut's runs (not of `--confirm`, which runs plain pytest). A Dask local cluster
started in mutmut's forked test process never finishes: the test runs into the wall-clock limit (80 s;
in a plain pytest with the same mutant switched on, it and the log test took 21 s together) and leaves an
orphaned `dask scheduler` behind, so every mutant reaching it would count as a timeout, a false kill.
Survivors of such a module still meet these tests through `--confirm`."""


def _toml_list(items: tuple[str, ...] | list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")


FORK_SAFE_CONFTEST = """

# Added by tools/mutate.py for mutation runs only. tqdm's default lock is a multiprocessing semaphore,
# created once in mutmut's parent process and shared by every test process forked from it: a mutant's
# tests killed at the timeout while a progress bar holds it leave it taken, and every later mutant whose
# tests draw a bar then waits forever (collect.py: all of `collect_demonstrations`' mutants "timed out").
# A thread lock is private to each fork; no monitor thread, so none holds a lock at a fork either.
import threading as _threading

from tqdm import tqdm as _tqdm

_tqdm.set_lock(_threading.RLock())
_tqdm.monitor_interval = 0
"""
"""Appended to the scratch copies' tests/conftest.py (`_fork_safe`)."""


def _fork_safe(folder: Path) -> None:
    """Append FORK_SAFE_CONFTEST to `folder`'s tests/conftest.py (a fresh copy of the project's)."""
    conftest = folder / "tests" / "conftest.py"
    conftest.write_text(conftest.read_text() + FORK_SAFE_CONFTEST)


def scratch(module: str) -> Path:
    """The module's scratch copy, `.mutmut/<module path with __ for />`."""
    return SCRATCH / module.replace("/", "__").removesuffix(".py")


def prepare(module: str, tests: tuple[str, ...]) -> Path:
    """A fresh scratch copy of the code with a [tool.mutmut] section for `module`."""
    folder = scratch(module)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, folder / pkg, ignore=IGNORE)
    _fork_safe(folder)
    shared = ROOT.parent / "shared"
    if shared.exists():
        (folder / "shared").symlink_to(shared.resolve(), target_is_directory=True)
    _write_settings(folder, module, tests)
    return folder


def _write_settings(folder: Path, module: str, tests: tuple[str, ...]) -> None:
    """The scratch copy's pyproject.toml: the project's plus a [tool.mutmut] section for `module`."""
    deselect = [arg for test in NOT_IN_FORKS.get(module, ()) for arg in ("--deselect", test)]
    section = "\n".join(
        [
            "",
            "[tool.mutmut]",
            f"source_paths = {_toml_list(list(PACKAGES[:-1]))}",
            f"only_mutate = {_toml_list([module])}",
            f"pytest_add_cli_args_test_selection = {_toml_list(tests)}",
            f"pytest_add_cli_args = {_toml_list(['-p', 'no:cacheprovider', '-x', *deselect])}",
            f"timeout_multiplier = {TIMEOUT_MULTIPLIER}",
            f"timeout_constant = {TIMEOUT_CONSTANT_BY_MODULE.get(module, TIMEOUT_CONSTANT)}",
            "",
        ]
    )
    (folder / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text() + section)


def _mutmut(folder: Path, *args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("mutmut")
    env = {**os.environ, "PYTHONPATH": "", "TORCH_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([str(exe), *args], cwd=folder, env=env, text=True, capture_output=True)


def _tests_of(module: str) -> tuple[str, ...]:
    """`module`'s test files from MODULES, refused when the module is not listed or a file is missing."""
    tests = MODULES.get(module)
    if tests is None:
        raise SystemExit(f"mutate: unknown module {module!r}; known: {', '.join(MODULES)}")
    for t in tests:
        if not (ROOT / t).exists():
            raise SystemExit(f"mutate: test file {t} for {module} does not exist")
    return tests


def run(module: str, max_children: int) -> dict[str, int]:
    """Mutate one module; print its survivors and score; return mutmut's counts."""
    tests = _tests_of(module)
    folder = prepare(module, tests)
    done = _mutmut(folder, "run", "--max-children", str(max_children))
    if done.returncode != 0:
        print(done.stdout[-4000:], done.stderr[-4000:], sep="\n", file=sys.stderr)
        raise SystemExit(f"mutate: mutmut run failed on {module} (exit {done.returncode})")
    return report(folder, module)


def report(folder: Path, module: str) -> dict[str, int]:
    """Print the survivors and the score of the scratch copy's current verdicts; return mutmut's counts."""
    _mutmut(folder, "export-cicd-stats")
    stats = json.loads((folder / "mutants" / "mutmut-cicd-stats.json").read_text())
    survivors = [
        line.strip().split(":")[0]
        for line in _mutmut(folder, "results").stdout.splitlines()
        if line.strip().endswith(("survived", "no tests"))
    ]
    if survivors:
        where = folder.relative_to(ROOT)
        print(f"survivors of {module} (diffs: cd {where} && ../../.venv/bin/mutmut show NAME):")
    for name in survivors:
        print(f"  {name}")
    tested = stats["total"] - stats.get("skipped", 0)
    killed = stats["killed"] + stats.get("timeout", 0)
    score = 100.0 * killed / tested if tested else float("nan")
    print(f"mutation {module}: {killed}/{tested} = {score:.1f} %  ({json.dumps(stats, sort_keys=True)})")
    return stats


def _meta(folder: Path, module: str) -> Path:
    meta = folder / "mutants" / (module + ".meta")
    if not meta.exists():
        raise SystemExit(f"mutate: {meta.relative_to(ROOT)} is missing: run `./dev mutate {module}` first")
    return meta


RETEST = (0, 33, None, 24, -24, 152)
"""mutmut exit codes `--survivors` re-tests: survived, no tests, not run yet, and timeouts. mutmut also
stops a mutant at a wall-clock limit (see TIMEOUT_CONSTANT), so on a loaded machine a mutant can
"time out" without its tests ever failing; such a timeout is a kill only if it repeats on a quiet one."""


def _earlier_run(module: str) -> Path:
    """The scratch copy of an earlier run of `module`, refused when missing or when the module's source
    changed since (its mutants would no longer be the module's)."""
    folder = scratch(module)
    if not folder.exists():
        raise SystemExit(f"mutate: no earlier run of {module} in {folder.relative_to(ROOT)}")
    if (folder / module).read_bytes() != (ROOT / module).read_bytes():
        raise SystemExit(f"mutate: {module} changed since its last run; run `./dev mutate {module}` in full")
    return folder


def _refresh(module: str, *folders: Path) -> None:
    """Copy the project's current tests and every source file except `module` into each folder.

    A re-test then runs against the project as it is now (a changed message in another module would
    otherwise fail the new tests in the scratch copy), while `module`, unchanged by `_earlier_run`'s check,
    keeps the mutated version mutmut made from it."""
    mutated = ROOT / module

    def ignore(directory: str, names: list[str]) -> set[str]:
        return set(IGNORE(directory, names)) | {n for n in names if Path(directory) / n == mutated}

    for folder in folders:
        for pkg in PACKAGES:
            shutil.copytree(ROOT / pkg, folder / pkg, ignore=ignore, dirs_exist_ok=True)
        _fork_safe(folder)


def rerun_survivors(module: str, max_children: int) -> dict[str, int]:
    """Re-test the survivors of an earlier run of `module`, the mutants it did not reach (a stopped run)
    and its timeouts (`RETEST`), against the current tests; keep every other verdict of that run.

    The scratch copy's tests and other sources are refreshed from the project (`_refresh`), and its
    mutmut settings rewritten (`_write_settings`); the module's source must be unchanged since that run
    (else the mutants are no longer the module's). mutmut forgets every verdict whose tests changed, so
    the other verdicts are written back from before the re-test: a mutant the earlier tests killed is
    still killed, as long as tests were only added or sharpened since, which is how survivors are killed
    here.
    """
    tests = _tests_of(module)
    folder = _earlier_run(module)
    meta = _meta(folder, module)
    before = json.loads(meta.read_text())["exit_code_by_key"]
    retest = [name for name, code in before.items() if code in RETEST]
    if not retest:
        print(f"mutate: {module} has no survivors, untested mutants or timeouts")
        return report(folder, module)
    _refresh(module, folder)
    _write_settings(folder, module, tests)
    done = _mutmut(folder, "run", "--max-children", str(max_children), *retest)
    if done.returncode != 0:
        print(done.stdout[-4000:], done.stderr[-4000:], sep="\n", file=sys.stderr)
        raise SystemExit(f"mutate: mutmut run failed on {module} (exit {done.returncode})")
    data = json.loads(meta.read_text())
    after = data["exit_code_by_key"]
    data["exit_code_by_key"] = {name: after.get(name) if name in retest else before[name] for name in before}
    meta.write_text(json.dumps(data))
    print(f"re-tested {len(retest)} mutants of {module}: {sum(after.get(n) == 1 for n in retest)} killed")
    return report(folder, module)


def _pytest_with_mutant(
    tree: Path, command: list[str], name: str, timeout_s: float | None = None
) -> tuple[int | None, str]:
    """Run `command` (a pytest) in the scratch copy's `tree` with mutant `name` switched on ("" for none),
    one torch thread; return its exit code (0 passed, 1 a test failed: a kill), None if it reached
    `timeout_s`, and the tail of its output. Used by `confirm_survivors` and `run_plain`, which judge a
    mutant in a fresh process.

    Raises:
        SystemExit: pytest could not run (exit 2-5), which is no verdict on the mutant.
    """
    env = {**os.environ, "PYTHONPATH": str(tree), "MUTANT_UNDER_TEST": name}
    env |= {"TORCH_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    try:
        done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None, ""
    output = f"{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    if done.returncode not in (0, 1):
        print(output, file=sys.stderr)
        what = name or "without a mutant"
        raise SystemExit(f"mutate: pytest could not run {what} (exit {done.returncode})")
    return done.returncode, output


def confirm_survivors(module: str, select: str | None = None) -> dict[str, int]:
    """Run every survivor of `module`'s last run against the module's whole test files, mutant active.

    mutmut runs, for a mutant, only the tests its stats run saw calling the mutated function; a
    module-scoped fixture is attributed to the first test that requests it, so the later tests that read
    the fixture's result are never run against the mutant (e.g. collect.py's counterfactual tests). Here
    each survivor gets `pytest -x` over the files of `MODULES` with `MUTANT_UNDER_TEST` set, in the scratch
    copy's `mutants/` tree; a failing run records it as killed. `select` (pytest -k) narrows the tests to
    the ones that read such fixtures, when the whole files are too slow to run once per survivor.
    """
    tests_run = _tests_of(module)  # one survivor at a time: each runs whole test files
    folder = _earlier_run(module)
    meta = _meta(folder, module)
    data = json.loads(meta.read_text())
    survivors = [name for name, code in data["exit_code_by_key"].items() if code in (0, 33)]
    tree = folder / "mutants"
    _refresh(module, folder, tree)
    killed = 0
    tests = f"the tests matching -k {select!r}" if select else "the whole test files"
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests_run]
    command += ["-k", select] if select else []

    clean, output = _pytest_with_mutant(tree, command, "")
    if clean != 0:  # a failure without any mutant would count as a kill of every survivor
        print(output, file=sys.stderr)
        raise SystemExit(f"mutate: {tests} of {module} fail without a mutant (exit {clean})")
    for name in survivors:
        code, _ = _pytest_with_mutant(tree, command, name)
        if code == 1:
            data["exit_code_by_key"][name] = 1
            killed += 1
        print(f"  {name}: {'killed by' if code == 1 else 'survives'} {tests}")
    meta.write_text(json.dumps(data))
    print(f"ran {len(survivors)} survivors of {module} against {tests}: {killed} killed")
    return report(folder, module)


PLAIN_TIMEOUT_S = 600
"""Wall-clock limit of one mutant's plain pytest run (`run_plain`); a run that reaches it is a timeout."""


def run_plain(module: str, max_children: int, only: str | None = None) -> dict[str, int]:
    """Run every mutant of `module`'s last run that has no verdict (not run, or a timeout), or only those
    whose names match the fnmatch pattern `only`, as a plain pytest of the module's test files with the
    mutant switched on, `max_children` at a time; record killed (a test failed) or survived.

    For modules whose mutants hang in mutmut's forked runner but fail in a plain pytest (online.py:
    `OnlineVBLLDecider.decide_batch__mutmut_1`, `phi = None`, times out there and fails in 31 s here): each
    run is a fresh process, as in `confirm_survivors`, so nothing is inherited from a parent that already
    ran the tests.
    """
    import fnmatch
    from concurrent.futures import ThreadPoolExecutor

    tests_run = _tests_of(module)
    folder = _earlier_run(module)
    meta = _meta(folder, module)
    data = json.loads(meta.read_text())
    codes = data["exit_code_by_key"]
    unjudged = [n for n, c in codes.items() if c in (None, 24, -24, 152)]
    to_run = [n for n in unjudged if only is None or fnmatch.fnmatch(n, only)]
    tree = folder / "mutants"
    _refresh(module, folder, tree)
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests_run]

    def with_mutant(name: str) -> int | None:
        return _pytest_with_mutant(tree, command, name, PLAIN_TIMEOUT_S)[0]

    if with_mutant("") != 0:  # a failure without any mutant would count as a kill of every mutant
        raise SystemExit(f"mutate: the test files of {module} fail (or time out) without a mutant")
    print(f"mutate: {len(to_run)} mutants of {module} in plain pytest, {max_children} at a time")
    with ThreadPoolExecutor(max(1, max_children)) as pool:
        for name, code in zip(to_run, pool.map(with_mutant, to_run), strict=True):
            codes[name] = -24 if code is None else {0: 0, 1: 1}[code]
            print(f"  {name}: {'timeout' if code is None else ('killed' if code == 1 else 'survived')}",
                  flush=True)  # fmt: skip
            meta.write_text(json.dumps(data))  # after each verdict, so a stopped run keeps what it did
    return report(folder, module)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help="module paths (default: all of MODULES, in order)")
    parser.add_argument("--list", action="store_true", help="print the modules and their test files")
    parser.add_argument("--max-children", type=int, default=1, help="parallel mutant runs (default 1)")
    parser.add_argument(
        "--survivors",
        action="store_true",
        help="re-test the survivors and untested mutants of each module's last run with the current tests",
    )
    parser.add_argument(
        "--confirm",
        action="store_true",
        help="run each survivor of the last run against the whole test files of its module",
    )
    parser.add_argument("-k", dest="select", default=None, help="with --confirm: pytest -k expression")
    parser.add_argument(
        "--plain",
        action="store_true",
        help="run the mutants without a verdict (not run, timeouts) in plain pytest, not mutmut's forks",
    )
    parser.add_argument("--only", default=None, help="with --plain: a glob over mutant names")
    args = parser.parse_args(argv)
    if args.list:
        for module, tests in MODULES.items():
            print(f"{module}: {' '.join(tests)}")
        return 0
    for module in args.modules or list(MODULES):
        if args.confirm:
            confirm_survivors(module, args.select)
        elif args.plain:
            run_plain(module, args.max_children, args.only)
        else:
            (rerun_survivors if args.survivors else run)(module, args.max_children)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
