"""Could the Foxglove SDK's MCAP writer (Rust core) replace darc's container code?

    python benchmarks/foxglove_writer.py                # 20 s darc run on ur5, 3 repeats

A darc run is simulated once (no recorder); then, repeat by repeat and interleaved:

- ``darc``: :class:`~darc_cli.recorders.mcap.McapRecorder` in this process
  (``process=False``, no 3-D channels: their encoding is the same work for either
  writer), in ``record_run`` minus the bare loop: NumPy block encoding, records,
  chunks, indexes, summary.
- ``encode``: only darc's NumPy block encoding of the same blocks (what any
  writer would still need: the SDK takes encoded messages).
- ``sdk``: every message of the ``darc`` file (read back beforehand, so decoding is
  not timed) logged as pre-encoded bytes on raw ``foxglove.Channel`` s of a
  ``foxglove.open_mcap`` writer (zstd, same schemas), then closed.

``sdk + encode`` against ``darc`` answers the question: the SDK carries the
container work if it costs less per step than what it would replace.
CPU time per simulated step; sizes in MB. The machine may be busy: compare ratios.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import foxglove
import numpy as np
from mcap.reader import make_reader

from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_writer import McapWriter
from darc_cli.recorders.rows import BLOCK_ROWS, block_rows
from darc_cli.runs import record_run
from darc_cli.simulation import prepare, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    config = {"robot": "ur5", "controller": {"kind": "darc"}, "scenario": "payload", "trajectory": "lissajous",
              "duration": args.duration}
    tmp = Path(tempfile.mkdtemp(prefix="darc-fxw-"))
    record = record_run(prepare(config), [McapRecorder(process=False, view_hz=None)], root=tmp / "ref")
    path = record.folder / "run.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        messages = [(ch.id, m.log_time, m.data) for _s, ch, m in reader.iter_messages(log_time_order=False)]
    prep = prepare(config)
    trace = simulate(prep).trace
    n = trace.steps_done
    times: dict[str, list[float]] = {"darc": [], "encode": [], "sdk": []}
    sizes: dict[str, float] = {"darc": path.stat().st_size / 1e6}
    for r in range(args.repeats):
        # darc: the whole recorder, in-process
        prep_r = prepare(config)
        rec = McapRecorder(process=False, view_hz=None)
        t0 = time.process_time()
        out = record_run(prep_r, [rec], root=tmp / f"darc{r}")  # loop included: subtract the bare loop below
        darc_cpu = time.process_time() - t0
        t0 = time.process_time()
        simulate(prepare(config))
        times["darc"].append(darc_cpu - (time.process_time() - t0))
        del out
        # encode only
        writer = McapWriter(rec.setup | {"path": str(tmp / f"enc{r}.mcap")})
        t0 = time.process_time()
        for a in range(0, n, BLOCK_ROWS):
            rows = block_rows(trace, slice(a, min(n, a + BLOCK_ROWS)))
            rows = dict(rows) | writer.static
            rows["seq"] = np.arange(a, min(n, a + BLOCK_ROWS))
            writer.encoder.encode(rows, rows["seq"].astype(np.uint32), np.round(rows["t"] * 1e9).astype(np.uint64))
        times["encode"].append(time.process_time() - t0)
        writer.file.close()
        # sdk: pre-encoded messages through the Rust writer
        ctx = foxglove.Context()
        target = tmp / f"sdk{r}.mcap"
        t0 = time.process_time()
        mcap = foxglove.open_mcap(str(target), context=ctx, allow_overwrite=True)
        chans = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            chans[cid] = foxglove.Channel(ch.topic, schema=foxglove.Schema(name=schema.name, encoding="protobuf",
                                                                           data=schema.data),
                                          message_encoding="protobuf", context=ctx, metadata=dict(ch.metadata))
        for cid, log_time, data in messages:
            chans[cid].log(data, log_time=log_time)
        mcap.close()
        times["sdk"].append(time.process_time() - t0)
        sizes["sdk"] = target.stat().st_size / 1e6
    per = {k: statistics.median(v) / n * 1e6 for k, v in times.items()}
    print(f"{n} steps, {len(messages)} messages, median of {args.repeats} (CPU µs per step)")
    print(f"darc recorder (container + encoding):      {per['darc']:.1f}")
    print(f"darc block encoding alone:                 {per['encode']:.1f}")
    both = per["sdk"] + per["encode"]
    print(f"SDK logging pre-encoded messages:          {per['sdk']:.1f}  (+ encoding = {both:.1f})")
    print(f"size MB: darc {sizes['darc']:.1f}, SDK {sizes['sdk']:.1f}")


if __name__ == "__main__":
    main()
