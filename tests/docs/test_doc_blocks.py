"""Every fenced block of README.md and docs/*.md is tagged, and every command block runs.

- ``sh`` blocks run in bash (``set -euo pipefail``) in a fresh directory with the venv's bin first
  on PATH, each in a process group of its own that is stopped afterwards (servers and workers a
  block starts with ``&`` with it). Blocks that serve run on ports the test picks:
  :func:`docharness.localize` maps ``http://127.0.0.1:8000`` and ``wavebench serve`` to the
  test's port and moto's ``127.0.0.1:5000`` / ``-p 5000`` to the test's moto port. Nothing else of
  a block's text changes; what a block takes as given (a run file, a token, the deployed stack) is
  declared in :data:`SPECS` (``inputs``, ``env``), and what the harness adds after a block
  (``epilogue``) is printed with the block when it fails.
- The AWS recipes run with the real AWS CLI (``aws``, awscli in the dev extra): docs/aws.md's
  "Run the same shape locally" starts moto and the workers, then README.md's and
  docs/pipeline.md's bucket recipes run against it, in one shell, as a reader follows them; docs/
  aws.md's "Submit a run" and the dead-letter read run against :func:`conftest.deployed` (moto and
  a worker standing in for the deployed stack, reached through ``AWS_ENDPOINT_URL``; the AWS CLI
  v1's ``aws sqs`` ignores that variable, so the dead-letter read gets ``--endpoint-url``, the one
  declared substitution of a command's text, in its spec's ``replace``).
- Blocks of the same text (README.md's serve-and-submit block, repeated in docs/cli.md) run once.
  Blocks a block is followed by in a reader's session (a server it started, a bucket it filled)
  run after it in the same shell (``then``).
- ``python`` blocks run per doc in one interpreter and namespace (tests/docs/run_python.py);
  docs/python.md's are run by tests/test_python_api.py against a server, and not again here.
- ``json`` blocks parse; ``jsonc`` ones after their ``//`` comments and ``...`` elisions are cut.
  ``sql``: Athena's ``MSCK REPAIR TABLE`` names a Glue table of infra/template.yaml; the SELECTs run
  in DuckDB over the result files of a processed run (Hive partitions as the Glue tables have
  them), other SQL is parsed by DuckDB. ``csv`` blocks parse as CSV; ``text`` blocks are listings.
- :data:`EXEMPT` lists the few command blocks that cannot run here, each pinned to its text.

All jobs run side by side (:data:`JOBS_AT_ONCE` at a time) in one module fixture; each block's test then checks
its own outcome.
"""

from __future__ import annotations

import importlib.util
import json
import re
import socket
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from docblocks import ROOT, Block, all_blocks, parse  # noqa: E402
from docharness import Outcome, base_env, link_checkout, run_process, run_python, run_shell  # noqa: E402

BLOCKS = all_blocks()
TAGS = {"sh", "python", "sql", "json", "jsonc", "csv", "text"}
POLL = Path(__file__).with_name("poll_status.py")
#: Jobs side by side: more than the 2 cores, as servers starting and waiters waiting leave them idle.
JOBS_AT_ONCE = 4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- Blocks that cannot run inside the suite: (file, first line, digest of the text) -> why, and what covers it.
# A block that changes or disappears fails test_exemptions_are_current (which prints the new digest).
EXEMPT: dict[tuple[str, str, str], str] = {
    ("README.md", "make demo", "c686394cee45"):
        "`make demo` serves the leaderboard until Ctrl-C and `make test` runs this suite: tests/test_demo.py runs "
        "the demo's code path (`wavebench demo --no-serve`), and the suite is what `make test` runs",
    ("docs/architecture.md", "make lint-imports", "75b3f162e65b"):
        "the suite's own checks: `make test` runs `make lint-imports`, and both test files are in the suite",
    ("docs/aws.md", "cp requirements/runtime.lock requirements.txt", "3cfc7a07bbd8"):
        "needs the SAM CLI and Docker (not installed, no network); tests/pipeline/test_infra.py checks the "
        "template with cfn-lint and the SAM translator offline",
    ("docs/aws.md", "sam deploy --guided --stack-name wavebench \\", "2d06c8a9b684"):
        "needs an AWS account and the SAM CLI; see tests/pipeline/test_infra.py",
    ("docs/aws.md", "aws cloudformation describe-stacks --stack-name wavebench --query 'Stacks[0].Outputs'",
     "5316fd98cfea"):
        "reads the outputs of a deployed CloudFormation stack; the bucket, queue and dead-letter queue it names "
        "are what the `deployed` fixture provisions on moto for the blocks after it",
    ("docs/energy-models.md", "pip install 'wavebench[fit]'", "319883b49c3c"):
        "installs from the package index; `make setup` installs fastsim==2.1.5 (Makefile FASTSIM), which the "
        "fit blocks of docs/energy-models.md then run",
    ("docs/sumo.md", "pip install wavebench[sumo]", "d440715050d2"):
        "installs from the package index; requirements/dev.lock holds the sumo extra, which docs/sumo.md's "
        "python block runs",
    ("docs/sumo.md", '.venv/bin/python -c "from wavebench.sim import sumo; from pathlib import Path; \\',
     "3356ebb96847"):
        "a 20 s SUMO benchmark on I-210; the same sumo.run call on the ring runs in docs/sumo.md's python block",
    ("docs/study.md", "# embedded pipeline in a data directory (no server needed)", "125abc447ffc"):
        "full paper studies (93 runs of 900-1920 s per seed), minutes to hours; tests/test_study.py runs "
        "`wavebench study paper` embedded, over HTTP, on dask and on SUMO on a small ring sweep, and "
        "README.md's quick-start runs a small sweep",
    ("docs/study.md", "wavebench study paper --seeds 0,1,2 --duration 1020 --workers 2 \\", "a231f8cb6953"):
        "the recorded three-seed study behind docs/study.md's figures (about an hour); see tests/test_study.py",
    ("docs/study.md", "WAVEBENCH_REPRODUCE=false wavebench study paper --engine sumo --seeds 0,1,2 --duration 1020 \\",
     "1c4c75adc4f4"):
        "the recorded SUMO study behind docs/study.md's figures (hours); tests/test_study.py runs the study on "
        "SUMO on a small sweep",
    ("docs/web.md", ".venv/bin/python -m pytest tests/web -q                   # API, auth, CLI and browser tests",
     "ebba681b14c5"):
        "runs the suite's own tests/web and `bench/bench_web.py` (`make bench`, minutes of wrk load)",
}


#: Blocks that fail because of a product bug (reported, not fixed here): run, and expected to fail, strictly,
#: so the mark must go when the bug is fixed. Pinned to their text like the exemptions.
KNOWN_BROKEN: dict[tuple[str, str, str], str] = {}


def broken_reason(block: Block) -> str | None:
    for (path, first, _digest), why in KNOWN_BROKEN.items():
        if block.path == path and block.first_line.startswith(first):
            return why
    return None


def exempt_reason(block: Block) -> str | None:
    for (path, first, _digest), why in EXEMPT.items():
        if block.path == path and block.first_line.startswith(first):
            return why
    return None


# --- How a block runs, where it needs more than a fresh directory.


@dataclass
class Ctx:
    """What a job runs against: the session's input files (made on first use) and the stand-in for the
    deployed stack."""

    lazy_inputs: object
    deployed: object

    @property
    def inputs(self):
        return self.lazy_inputs.get()


@dataclass
class Spec:
    """How one block runs; the defaults: bash in a fresh directory, no inputs, a 120 s limit."""

    cwd: str = "tmp"  # "repo": the block names the checkout's files (it is run there, reading only)
    inputs: dict[str, str] = field(default_factory=dict)  # file in the directory -> Inputs name or "block:<key>"
    env: Callable[[Ctx], dict[str, str]] | None = None  # variables a block takes as given
    separate: bool = False  # python: every block in an interpreter of its own (not one namespace)
    then: tuple[str, ...] = ()  # blocks run after it in the same shell and directory (keys of SPECS)
    epilogue: str = ""  # bash the harness runs after the blocks, before stopping their processes
    replace: Callable[[Ctx], dict[str, str]] | None = None  # further declared substitutions of the text
    check: Callable[[Outcome, Ctx], None] | None = None
    timeout_s: float = 120.0
    weight: float = 0.0  # [s] about what it takes: the heaviest jobs start first, the light ones fill in


def _files(*names: str) -> Callable[[Outcome, Ctx], None]:
    def check(out: Outcome, ctx: Ctx) -> None:
        missing = [n for n in names if not (out.cwd / n).exists()]
        assert not missing, f"{out.label}: promised files missing: {missing}"
    return check


RUN_DONE = re.compile(r"(?m)^(r\d{8}T\d{6}-[0-9a-f]{8})\tdone\t")  # `status` and `reprocess` lines


def _check_simulate(out: Outcome, ctx: Ctx) -> None:
    _files("ring.parquet", "fs.parquet", "i210.parquet")(out, ctx)
    assert '"fuel_economy_mpg"' in out.stdout and "unstable_speed_range_m_per_s" in out.stdout


def _check_serve(out: Outcome, ctx: Ctx) -> None:
    _files(*(f"runs/fs-seed{i}.parquet" for i in range(3)))(out, ctx)
    done = RUN_DONE.findall(out.stdout)  # `status`: one line per run
    assert len(done) == 3 and len(set(done)) == 3, out.stdout[-3000:]


def _check_rerank(out: Outcome, ctx: Ctx) -> None:
    _files("f150.json", "families/f150.json")(out, ctx)
    assert RUN_DONE.findall(out.stdout) == [ctx.inputs.run_id], out.stdout[-3000:]
    assert "re-processed 1 run(s)" in out.stderr and "1 done" in out.stderr, out.stderr[-2000:]


def _check_study(out: Outcome, ctx: Ctx) -> None:
    _files("study/table.csv", "study/entries.csv", "study/figure.png", "study/summary.md")(out, ctx)
    entries = (out.cwd / "study" / "entries.csv").read_text().splitlines()
    assert len(entries) == 1 + 3, entries  # baseline, FollowerStopper and IDM+R, each over two seeds


def _check_recipes(out: Outcome, ctx: Ctx) -> None:
    # The epilogue printed one line per run written into the bucket: README's and pipeline.md's.
    states = [json.loads(m) for m in re.findall(r'\{"run_id": .*\}$', out.stdout, flags=re.M)]
    assert len(states) == 2 and all(s["status"] == "done" for s in states), states


def _check_deployed(out: Outcome, ctx: Ctx) -> None:
    poll = _load(POLL, "doc_poll_status")
    assert poll.main(ctx.deployed.endpoint, ctx.deployed.bucket, 1, 60.0) == 0, "the run did not end done"


def _check_web(out: Outcome, ctx: Ctx) -> None:
    assert re.search(r"HTTP/1.1 202", out.stdout), out.stdout[-2000:]
    last = out.stdout.rindex('{"job_id"')  # the last curl's answer (the one before it has no newline)
    job = json.loads(out.stdout[last:])
    assert job["kind"] == "reprocess" and job["status"] in ("queued", "running", "done"), job


def _check_fit(out: Outcome, ctx: Ctx) -> None:
    _files("fastsim-3.json", "dir/fastsim-3.json")(out, ctx)
    assert "fastsim-3" in out.stdout


#: Declared for the blocks that serve: the server's re-simulation of every done run (docs/pipeline.md,
#: "reproduce") is off; no block waits for it, and it would only take the cores from the other blocks.
NO_RESIMULATION = {"WAVEBENCH_REPRODUCE": "false"}

#: docs/controllers.md's plugin, which the doc says to save as gentle.py.
GENTLE = "block:docs/controllers.md:from dataclasses import dataclass\n\nimport numpy as np\n\nfrom wavebench.sim.controllers import register_function_controller"

#: README.md's and docs/cli.md's serve-and-submit block: the same text, run once.
SERVE = Spec(env=lambda c: NO_RESIMULATION, check=_check_serve, weight=45)

SPECS: dict[str, Spec] = {
    "README.md:wavebench simulate ring-22-v1 --out ring.parquet": Spec(check=_check_simulate, weight=20),
    "README.md:wavebench simulate ring-22-v1 -c follower-stopper -p v_des=4 --seeds 0-2": SERVE,
    "docs/cli.md:wavebench simulate ring-22-v1 -c follower-stopper -p v_des=4 --seeds 0-2": SERVE,  # the same text
    # The runs of the block above are in ./wavebench-data: here a data directory with one processed run.
    "README.md:wavebench energy list": Spec(inputs={"wavebench-data": "data"}, check=_check_rerank, weight=30),
    "README.md:wavebench study paper": Spec(check=_check_study, weight=40),
    # The local stack, then the two bucket recipes against it, as a reader follows them.
    "docs/aws.md:.venv/bin/moto_server -H 127.0.0.1 -p 5000 &": Spec(
        then=("README.md:BUCKET=wavebench", "docs/pipeline.md:RUN=r$(date -u +%Y%m%dT%H%M%S)-$(openssl rand -hex 4)"),
        env=lambda c: {"WAVEBENCH_WAIT_TIME_S": "1"},  # the workers' long poll: `--once` ends 1 s after the queue
        epilogue='python "{poll}" "$AWS_ENDPOINT_URL" "$BUCKET" 2 60', check=_check_recipes, weight=45),
    "README.md:BUCKET=wavebench": Spec(),  # part of the aws.md sequence above
    "docs/pipeline.md:RUN=r$(date -u +%Y%m%dT%H%M%S)-$(openssl rand -hex 4)": Spec(),  # likewise
    "docs/aws.md:.venv/bin/cfn-lint infra/template.yaml": Spec(cwd="repo"),
    "docs/aws.md:BUCKET=wavebench-runs-123456789012": Spec(
        env=lambda c: {"AWS_ENDPOINT_URL": c.deployed.endpoint}, check=_check_deployed),
    # The AWS CLI v1's sqs commands ignore AWS_ENDPOINT_URL (and the config file's endpoint_url): on the
    # stand-in they get --endpoint-url.
    "docs/aws.md:aws sqs receive-message --queue-url $DLQ --max-number-of-messages 10": Spec(
        env=lambda c: {"DLQ": c.deployed.dlq_url},
        replace=lambda c: {"aws sqs ": f"aws sqs --endpoint-url {c.deployed.endpoint} "}),
    "docs/controllers.md:wavebench simulate ring-22-v1 --plugin gentle.py": Spec(
        inputs={"gentle.py": GENTLE}, check=_files("ring.parquet")),
    "docs/controllers.md:WAVEBENCH_PLUGINS=gentle.py": Spec(inputs={"gentle.py": GENTLE}),
    "docs/energy-models.md:wavebench energy list": Spec(inputs={"my-family.json": "my-family.json"}),
    "docs/energy-models.md:wavebench energy fit --list": Spec(check=_check_fit, weight=40),
    "docs/kpis.md:wavebench kpis run.parquet --scenario ring-22-v1": Spec(
        inputs={"run.parquet": "ring.parquet", "run.csv": "ring.csv"}),
    "docs/pipeline.md:wavebench reprocess --all --dry-run --data data/mine": Spec(
        inputs={"data/mine": "data"}, env=lambda c: {"RUN_ID": c.inputs.run_id}),
    "docs/python.md:wavebench serve --data ./wavebench-data &": Spec(env=lambda c: NO_RESIMULATION,
        epilogue="curl -sf --retry 30 --retry-connrefused --retry-delay 1 -o /dev/null http://127.0.0.1:8000/healthz"),
    "docs/simulation.md:wavebench simulate ring-22-v1 --out ring.parquet": Spec(
        check=_files("ring.parquet", "fs.parquet", "ring-sumo.csv"), weight=20),
    "docs/stability.md:wavebench stability": Spec(check=_files("ovftl.png")),
    "docs/web.md:TOKEN=$(wavebench token create --name my-lab --data ./wavebench-data)": Spec(
        inputs={"run.parquet": "ring.parquet"}, env=lambda c: NO_RESIMULATION, then=("docs/web.md:curl -si -X POST http://127.0.0.1:8000/api/v1/reprocess",),
        check=_check_web, weight=20),
    "docs/web.md:curl -si -X POST http://127.0.0.1:8000/api/v1/reprocess": Spec(),  # after web.md's first block
}


#: The python blocks of a doc run as one job, in one namespace: by doc.
PY_SPECS: dict[str, Spec] = {
    # The plugin is run as written, then loaded from gentle.py "from Python": separate interpreters.
    "docs/controllers.md": Spec(inputs={"gentle.py": GENTLE}, separate=True),
    "docs/energy-models.md": Spec(inputs={"my-families": "my-families"},
                                                     check=_files("fastsim-f150.json")),
    "docs/kpis.md": Spec(inputs={"run.parquet": "ring.parquet"}),
    "docs/pipeline.md": Spec(inputs={"run.csv": "human.csv"}),  # its metadata says controller "idm"
    "docs/stability.md": Spec(check=_files("idm.png")),
    "docs/sumo.md": Spec(check=_files("ring.parquet")),
    "docs/trajectory-format.md": Spec(
        inputs={"run.parquet": "ring.parquet", "run.csv": "ring.csv",
                "my_run.csv": "block:docs/trajectory-format.md:time_step,id,x,speed"},
        check=_files("my_run.parquet")),
}

def key_of(block: Block) -> str:
    """``path:text``: a key of SPECS names the block whose key starts with it (its first line, or more)."""
    return f"{block.path}:{block.text.lstrip()}"


def find(key: str) -> Block:
    found = [b for b in BLOCKS if key_of(b).startswith(key)]
    assert len(found) == 1, f"{key!r} names {len(found)} blocks"
    return found[0]


def spec_of(block: Block) -> tuple[str | None, Spec]:
    matches = [k for k in SPECS if key_of(block).startswith(k)]
    return (matches[0], SPECS[matches[0]]) if matches else (None, Spec())


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


# --- The jobs.

SEQUENCED = {k for s in SPECS.values() for k in s.then}
SHELL = [b for b in BLOCKS if b.tag == "sh" and exempt_reason(b) is None]
SHELL_JOBS = [b for b in SHELL if not any(key_of(b).startswith(k) for k in SEQUENCED)]
PYTHON_DOCS = sorted({b.path for b in BLOCKS if b.tag == "python" and b.path != "docs/python.md"})


def python_blocks_of(path: str) -> list[Block]:
    return [b for b in BLOCKS if b.path == path and b.tag == "python"]


@dataclass
class Job:
    label: str
    kind: str  # "sh" | "python"
    blocks: list[Block]
    spec: Spec
    also: list[Block] = field(default_factory=list)  # blocks of the same text, which this job stands for


def jobs() -> list[Job]:
    """One job per shell block (with the blocks it is followed by) and per doc's python blocks; blocks of
    the same text and spec (README.md's quick start, repeated in docs/cli.md) are one job."""
    out: list[Job] = []
    seen: dict[tuple, Job] = {}
    for b in SHELL_JOBS:
        spec = spec_of(b)[1]
        same = seen.get((b.text, id(spec)))
        if same:
            same.also.append(b)  # run once; its outcome stands for this block too
            continue
        job = Job(label=f"{b.path.replace('/', '_')}-{b.line}", kind="sh", blocks=[b, *(find(k) for k in spec.then)],
                  spec=spec)
        seen[(b.text, id(spec))] = job
        out.append(job)
    for path in PYTHON_DOCS:
        blocks = python_blocks_of(path)
        out.append(Job(label=f"{path.replace('/', '_')}-python", kind="python", blocks=blocks,
                       spec=PY_SPECS.get(path, Spec())))
    return out


def _prepare(job: Job, ctx: Ctx, tmp: Path) -> Path:
    cwd = tmp / job.label
    cwd.mkdir()
    link_checkout(cwd)
    for dest, source in job.spec.inputs.items():
        if source.startswith("block:"):
            (cwd / dest).write_text(find(source.removeprefix("block:")).text)
        else:
            ctx.inputs.copy(source, cwd / dest)
    return cwd


def run_job(job: Job, ctx: Ctx, tmp: Path) -> Outcome:
    cwd = _prepare(job, ctx, tmp)
    home = tmp / f"{job.label}-home"
    home.mkdir()
    env = base_env(home)
    if job.spec.env:
        env.update(job.spec.env(ctx))
    if job.kind == "python" and job.spec.separate:
        runs = [run_python(f"{job.label}-{b.line}", [b], cwd=cwd, env=env, timeout_s=job.spec.timeout_s)
                for b in job.blocks]
        failed = [r for r in runs if r.returncode != 0]
        return failed[0] if failed else runs[-1]
    if job.kind == "python":
        return run_python(job.label, job.blocks, cwd=cwd, env=env, timeout_s=job.spec.timeout_s)
    blocks = list(job.blocks)
    for old, new in (job.spec.replace(ctx) if job.spec.replace else {}).items():
        blocks = [Block(b.path, b.line, b.tag, b.text.replace(old, new)) for b in blocks]
    if job.spec.epilogue:
        blocks.append(Block(path="<harness epilogue>", line=0, tag="sh",
                            text=job.spec.epilogue.format(poll=POLL) + "\n"))
    text = "".join(b.text for b in blocks)
    port = free_port() if "8000" in text or "wavebench serve" in text else None
    moto_port = free_port() if "5000" in text else None
    if job.spec.cwd == "repo":
        return _run_in_repo(job, blocks, cwd, env)
    return run_shell(job.label, blocks, cwd=cwd, env=env, timeout_s=job.spec.timeout_s, port=port,
                     moto_port=moto_port)


def _run_in_repo(job: Job, blocks: list[Block], cwd: Path, env: dict[str, str]) -> Outcome:
    """A block that names the checkout's files (infra/template.yaml) runs from its root, reading only:
    its script and output files stay in the job's own directory."""
    script = "set -euo pipefail\n" + "\n".join(b.text for b in blocks)
    (cwd / f".{job.label}.sh").write_text(script)
    out = run_process(job.label, ["bash", "-c", f'cd "{ROOT}" && bash "{cwd / f".{job.label}.sh"}"'], cwd=cwd,
                      env=env, timeout_s=job.spec.timeout_s, script=script)
    return out


@pytest.fixture(scope="module")
def outcomes(lazy_inputs, deployed, tmp_path_factory) -> dict[str, Outcome]:
    ctx = Ctx(lazy_inputs=lazy_inputs, deployed=deployed)
    tmp = tmp_path_factory.mktemp("doc-blocks")
    todo = jobs()
    # The longest first, so that the short ones fill in beside them.
    todo.sort(key=lambda j: -j.spec.weight)
    with ThreadPoolExecutor(max_workers=JOBS_AT_ONCE) as pool:
        # The inputs are made beside the first jobs (those that need none run meanwhile).
        made = pool.submit(lazy_inputs.get)
        futures = {j.label: pool.submit(run_job, j, ctx, tmp) for j in todo}
        made.result()
        done = {label: f.result() for label, f in futures.items()}
    (tmp / "walls.json").write_text(json.dumps({k: round(v.wall_s, 1) for k, v in done.items()}, indent=1))
    for j in todo:
        done[j.label].extra["job"] = j
        done[j.label].extra["ctx"] = ctx
    return done


def _outcome_for(block: Block, outcomes: dict[str, Outcome]) -> Outcome:
    for out in outcomes.values():
        if block in out.extra["job"].blocks or block in out.extra["job"].also:
            return out
    raise AssertionError(f"{block.where} was not run")


# --- Tests.


def test_every_block_is_tagged() -> None:
    untagged = [b.where for b in BLOCKS if not b.tag]
    assert not untagged, f"fenced blocks without a language tag: {untagged}"
    unknown = [(b.where, b.tag) for b in BLOCKS if b.tag not in TAGS]
    assert not unknown, f"tags other than {sorted(TAGS)}: {unknown}"


def test_the_parser_finds_indented_and_tagged_fences() -> None:
    text = "a\n```sh\nls\n```\n- item\n\n  ```python\n  x = 1\n  ```\n```\nplain\n```\n"
    found = parse(text, "t.md")
    assert [(b.line, b.tag, b.text) for b in found] == [(2, "sh", "ls\n"), (7, "python", "x = 1\n"), (10, "", "plain\n")]
    with pytest.raises(ValueError, match="t.md:1"):
        parse("```sh\nls\n", "t.md")


def test_exemptions_are_current() -> None:
    stale = []
    for (path, first, digest), _why in {**EXEMPT, **KNOWN_BROKEN}.items():
        found = [b for b in BLOCKS if b.path == path and b.first_line.startswith(first)]
        if len(found) != 1 or found[0].digest != digest:
            stale.append((path, first, digest, [b.digest for b in found]))
    assert not stale, ("exempted blocks changed or disappeared (path, first line, pinned digest, digests now): "
                       f"{stale}")
    assert all(b.tag == "sh" for b in BLOCKS if exempt_reason(b)), "only command blocks are exempt"


def test_every_spec_names_one_block() -> None:
    for key in SPECS:
        find(key)
    assert set(PY_SPECS) <= set(PYTHON_DOCS)
    sequenced = [find(k) for k in SEQUENCED]
    assert all(b.tag == "sh" for b in sequenced)


def test_python_md_is_run_by_test_python_api() -> None:
    api = _load(ROOT / "tests" / "test_python_api.py", "doc_blocks_python_api")
    found = api.python_blocks((ROOT / "docs" / "python.md").read_text())
    ours = [b.text for b in python_blocks_of("docs/python.md")]
    assert ours and found == ours, "tests/test_python_api.py no longer runs every python block of docs/python.md"


@pytest.mark.parametrize("block", [pytest.param(b, marks=pytest.mark.xfail(reason=broken_reason(b), strict=True))
                                   if broken_reason(b) else b for b in SHELL], ids=lambda b: b.where)
def test_shell_block_runs(block: Block, outcomes) -> None:
    out = _outcome_for(block, outcomes)
    assert out.returncode == 0, out.explain()
    spec = out.extra["job"].spec
    if spec.check:
        spec.check(out, out.extra["ctx"])


@pytest.mark.parametrize("path", PYTHON_DOCS)
def test_python_blocks_run(path: str, outcomes) -> None:
    out = outcomes[f"{path.replace('/', '_')}-python"]
    assert out.returncode == 0, out.explain()
    spec = out.extra["job"].spec
    if spec.check:
        spec.check(out, out.extra["ctx"])


def strip_jsonc(text: str) -> str:
    """A ``jsonc`` block as JSON: ``//`` comments (outside strings) and ``...`` / ``…`` elisions cut."""
    lines = []
    for line in text.splitlines():
        in_string, cut = False, len(line)
        for i, ch in enumerate(line):
            if ch == '"' and (i == 0 or line[i - 1] != "\\"):
                in_string = not in_string
            elif not in_string and line.startswith("//", i):
                cut = i
                break
        lines.append(line[:cut])
    text = "\n".join(lines)
    text = re.sub(r',\s*(\.\.\.|…)(?=\s*[\]}])', "", text)  # [a, ...] and {"k": 1, ...}
    text = re.sub(r'(?<=[\[{])\s*(\.\.\.|…)\s*(?=[\]}])', "", text)  # [...]
    return text


JSON_BLOCKS = [b for b in BLOCKS if b.tag in ("json", "jsonc")]


@pytest.mark.parametrize("block", JSON_BLOCKS, ids=lambda b: b.where)
def test_json_block_parses(block: Block, inputs) -> None:
    doc = json.loads(strip_jsonc(block.text) if block.tag == "jsonc" else block.text)
    if block.path == "docs/pipeline.md":  # metadata.json: the fields of RunMetadata
        from wavebench.pipeline.records import RunMetadata

        RunMetadata.model_validate(doc)
    if block.path == "docs/trajectory-format.md":  # a provenance record: the keys a real one has
        from wavebench.core import provenance

        assert set(doc) == set(provenance.read(inputs.root / "ring.parquet"))
    if block.path == "docs/energy-models.md":
        # A family file's skeleton ("..." for the coefficients, so the validator would refuse it): the
        # fields of a real family file, the packaged pfm-v2 (which load_family accepts).
        from wavebench.energy.families import load_family

        real_path = ROOT / "energy" / "data" / "families" / "pfm-v2.json"
        real = json.loads(real_path.read_text())
        assert load_family(real_path).id == "pfm-v2"
        assert set(doc) == set(real), set(doc) ^ set(real)
        real_class = next(iter(real["classes"].values()))
        assert all(set(c) <= set(real_class) for c in doc["classes"].values())
        assert all(set(d) == set(real["distributions"][0]) for d in doc["distributions"])
        assert all(set(c) <= set(real["checks"][0]) for c in doc["checks"])


def test_the_jsonc_reader_cuts_comments_and_elisions() -> None:
    assert json.loads(strip_jsonc('{"a": "http://x", // c\n "b": [1, ...], "c": {"d": 1, ...}, "e": [...]}')) == \
        {"a": "http://x", "b": [1], "c": {"d": 1}, "e": []}


SQL_BLOCKS = [b for b in BLOCKS if b.tag == "sql"]
#: docs/aws.md's Athena queries read the I-210 runs of a bucket; the local store here holds a ring run.
ATHENA_SCENARIO = ("'i210-5lane-v1'", "'ring-22-v1'")


@pytest.mark.parametrize("block", SQL_BLOCKS, ids=lambda b: b.where)
def test_sql_block(block: Block, inputs) -> None:
    import duckdb

    text = block.text.strip()
    if text.startswith("MSCK"):
        import yaml

        template = (ROOT / "infra" / "template.yaml").read_text()
        glue = {r["Properties"]["TableInput"]["Name"] for r in yaml.safe_load(re.sub(r"!\w+", "", template))
                ["Resources"].values() if r["Type"] == "AWS::Glue::Table"}
        tables = re.findall(r"(?m)^MSCK REPAIR TABLE wavebench\.(\w+);$", text)
        assert tables and len(tables) == len(text.splitlines()) and set(tables) <= glue, (tables, glue)
        return
    if text.upper().startswith("SELECT") and "wavebench." in text:
        from wavebench.energy.fuel_models import ENERGY_VERSION

        for version in re.findall(r"energy = '([^']+)'", text):
            assert version == ENERGY_VERSION, f"{block.where}: energy version {version}, current {ENERGY_VERSION}"
        store = next((inputs.root / "data" / "store").iterdir()) / "results"
        con = duckdb.connect()
        con.execute("CREATE SCHEMA wavebench")
        for table in ("run_kpis", "trajectories"):
            con.execute(f"CREATE VIEW wavebench.{table} AS SELECT * FROM read_parquet('{store}/{table}/**/*.parquet', "
                        "hive_partitioning = true, hive_types_autocast = false)")
        rows = con.execute(text.replace(*ATHENA_SCENARIO)).fetchall()
        assert rows, f"{block.where} found nothing in the run's results"
        if "run_kpis" in text:
            assert rows[0][0] == "follower-stopper" and rows[0][3] == 1 and rows[0][2] > 0, rows
        else:
            assert all(r[1] > 0 and r[2] == 1 for r in rows), rows
        return
    duckdb.extract_statements(text if text.upper().startswith(("SELECT", "WITH")) else f"SELECT {text}")


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.tag == "csv"], ids=lambda b: b.where)
def test_csv_block_parses(block: Block, tmp_path) -> None:
    import pyarrow.csv as pacsv

    path = tmp_path / "block.csv"
    path.write_text(block.text)
    table = pacsv.read_csv(path)
    assert table.num_rows > 0 and {"time_step", "id"} <= set(table.column_names)


def test_adding_a_kpi_listings_are_what_its_test_applies() -> None:
    applied = (ROOT / "tests" / "web" / "test_adding_a_kpi.py").read_text()
    listings = [b for b in BLOCKS if b.path == "docs/kpis.md" and b.tag == "text" and "max_speed_m_per_s" in b.text]
    assert len(listings) == 2
    for b in listings:
        for line in b.text.splitlines():
            line = line.strip()
            if line and line != "FROM ...":
                assert line.replace('"', '\\"') in applied or line in applied, f"{b.where}: {line!r} not in the test"


def test_nothing_is_left_out() -> None:
    """Every block is accounted for: run, parsed, exempt, or a listing."""
    for b in BLOCKS:
        if b.tag == "sh":
            assert exempt_reason(b) or b in SHELL
        elif b.tag == "python":
            assert b.path == "docs/python.md" or b.path in PYTHON_DOCS

