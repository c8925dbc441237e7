"""The worst single files found, and what they hold up: a `wavebench serve` with its consumers
(two by default) is sent one heavy file valid up to just inside ``max_rows`` and, right after it,
a small ring run; the ring run's upload-to-done time is compared with the same run's on the idle
server, measured first in the same run. Then the empty-step bomb: a gzip of 104 M empty FCD
``<timestep/>`` elements, refused at ``max_time_steps``.

    .venv/bin/python bench/bench_hostile.py                 # 50 M rows (about 5 minutes)
    .venv/bin/python bench/bench_hostile.py --rows 5000000  # a smaller heavy file
    .venv/bin/python bench/bench_hostile.py --consumers 1   # what one consumer does: the ring run waits

Whole server process (``bench_web.start_server``), bytecode as the install left it.
"""

from __future__ import annotations

import argparse
import gzip
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_web import start_server  # noqa: E402
from trajectories import ring_wave, write  # noqa: E402  (tests/web, put on the path by bench_web)

from wavebench.client import Client  # noqa: E402
from wavebench.web.auth import TokenStore  # noqa: E402

SCENARIO = "highway-1lane-v1"


def heavy_csv(path: Path, rows: int, dt: float = 0.4, speed: float = 20.0, headway_s: float = 1.6,
              length_m: float = 2800.0) -> int:
    """A valid, gzipped CSV of about ``rows`` rows on SCENARIO's road: a vehicle enters every
    ``headway_s`` and drives the ``length_m`` at ``speed`` [m/s] (about 87 on the road at a time),
    for as many steps of ``dt`` as the rows take. Returns the rows written."""
    on_road_s = length_m / speed
    steps = int(rows / (on_road_s / headway_s))
    written, writer = 0, None
    with pa.CompressedOutputStream(str(path), "gzip") as out:
        for s0 in range(0, steps, 2000):
            t = np.round(np.arange(s0, min(steps, s0 + 2000)) * dt, 2)
            lo = np.maximum(0, np.floor((t - on_road_s) / headway_s).astype(np.int64) + 1)
            hi = np.floor(t / headway_s).astype(np.int64)
            n = np.maximum(0, hi - lo + 1)
            tt = np.repeat(t, n)
            k = np.repeat(lo, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
            x = speed * (tt - k * headway_s)
            keep = x < length_m
            table = pa.table({"time_step": tt[keep], "id": pa.array(np.char.add("human_", k[keep].astype(str))),
                              "x": x[keep], "speed": np.full(int(keep.sum()), speed)})
            if writer is None:
                writer = pacsv.CSVWriter(out, table.schema)
            writer.write_table(table)
            written += table.num_rows
        writer.close()
    return written


def step_bomb(path: Path, steps: int = 104_000_000) -> None:
    head = b'<fcd-export><timestep time="0.00"><vehicle id="human_0" x="0" y="0" speed="1" lane="e_0" pos="0"/>'
    path.write_bytes(gzip.compress(head + b"</timestep>" + b'<timestep time="0.40"/>' * steps + b"</fcd-export>", 6))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=49_000_000, help="rows of the heavy file")
    parser.add_argument("--consumers", type=int, default=2, help="consumer processes of the server")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="wavebench-hostile-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        heavy = tmp / "heavy.csv.gz"
        rows = heavy_csv(heavy, args.rows)
        bomb = tmp / "steps.xml.gz"
        step_bomb(bomb)
        ring = write(ring_wave(amplitude=2.0), tmp / "ring.parquet")
        print(f"files: heavy {rows / 1e6:.0f} M rows ({heavy.stat().st_size / 1e6:.0f} MB gzip), step bomb "
              f"{bomb.stat().st_size / 1e6:.1f} MB gzip; built in {time.perf_counter() - t0:.0f} s")

        data = tmp / "data"
        data.mkdir()
        token = TokenStore.in_data_dir(data).create("bench", admin=False)
        os.environ["WAVEBENCH_SERVER_CONSUMERS"] = str(args.consumers)
        proc, url = start_server(data, consumer=True)
        try:
            with Client(url, token, timeout_s=900) as client:
                def ring_s(seed: int) -> float:
                    start = time.perf_counter()
                    run = client.submit(ring, scenario="ring-22-v1", controller="idm", seed=seed, wait=True,
                                        timeout_s=900)
                    assert run["status"] == "done", run
                    return time.perf_counter() - start

                idle = min(ring_s(0), ring_s(1))
                print(f"ring run, idle server: {idle:.2f} s from upload to done")

                heavy_box: list = []
                started = time.perf_counter()
                accepted = client.submit(heavy, scenario=SCENARIO, controller="idm")
                uploaded = time.perf_counter() - started

                def settle() -> None:
                    heavy_box.append(client.wait(accepted["run_id"], timeout_s=1800))
                    heavy_box.append(time.perf_counter() - started)

                waiter = threading.Thread(target=settle)
                waiter.start()
                during = ring_s(2)
                waiter.join(1800)
                status = heavy_box[0]["status"]
                if status != "done":
                    status += f" ({(heavy_box[0].get('reasons') or [{}])[0].get('message', '')[:100]})"
                print(f"heavy file: uploaded in {uploaded:.1f} s, {status} {heavy_box[1]:.0f} s after its upload "
                      f"began ({heavy_box[1] - uploaded:.0f} s holding one consumer)")
                print(f"ring run submitted right after it: {during:.2f} s from upload to done = {during / idle:.2f}x "
                      f"idle ({args.consumers} consumer{'s' if args.consumers > 1 else ''})")

                start = time.perf_counter()
                run = client.submit(bomb, scenario=SCENARIO, controller="idm", wait=True, timeout_s=900)
                reason = (run.get("reasons") or [{}])[0].get("message", "")
                print(f"step bomb: {run['status']} in {time.perf_counter() - start:.1f} s from upload: {reason[:110]}")
        finally:
            proc.terminate()
            proc.wait(60)


if __name__ == "__main__":
    main()
