"""The writers' memory does not grow with the run: what they keep per block is a summary's few bytes.

The MCAP writer and the Rerun scene are fed blocks of synthetic rows (the shapes of a
real ur5 darc run) directly, as the writer processes feed them, and what they retain is
measured with ``tracemalloc`` (the MCAP writer) or counted in the file they wrote (the
Rerun chunks, whose metadata Rerun's file sink keeps in memory for the .rrd footer).
"""

from __future__ import annotations

import gc
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from darc_cli.recorders import RunContext
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.rerun import RerunRecorder
from darc_cli.recorders.rerun_scene import FLUSH_SEGMENTS, PATH_SEGMENTS, Scene
from darc_cli.recorders.rows import BLOCK_ROWS, row_shapes
from darc_cli.recorders.rundata import stop_event
from darc_cli.simulation import prepare

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process


@pytest.fixture(scope="module")
def prep():
    return prepare({"robot": "ur5", "controller": {"kind": "darc"}, "duration": 1.0})


def context(prep, folder: Path) -> RunContext:
    return RunContext(folder=folder, run_id="memory", config=prep.config, config_toml="x = 1\n", robot=prep.robot,
                      desired_path=prep.desired_path, controller="darc", parameter_names=prep.parameter_names,
                      theta_min=prep.controller.theta_min, theta_max=prep.controller.theta_max, versions={})


def blocks(shapes: dict[str, tuple[int, ...]], count: int, start: int = 0):
    """``count`` blocks of plausible rows (small joint angles, unit rotations) from block ``start`` on."""
    rng = np.random.default_rng(start)
    for b in range(start, start + count):
        k = np.arange(b * BLOCK_ROWS, (b + 1) * BLOCK_ROWS)
        rows = {name: 0.1 * rng.standard_normal((BLOCK_ROWS, *shape)) for name, shape in shapes.items()}
        rows["t"], rows["saturated"] = k * 1e-3, (k % 700 < 3).astype(float)
        rows["R"] = rows["R_d"] = np.broadcast_to(np.eye(3), (BLOCK_ROWS, 3, 3))
        if "seq" in rows:
            rows["seq"] = k.astype(float)
        yield rows


def test_mcap_writer_keeps_a_few_hundred_bytes_per_chunk(prep, tmp_path):
    """Over 100 blocks the MCAP writer retains < 400 B per chunk (its summary's chunk index record), the
    3-D view's desired path is an array dropped once drawn, and the file it then finishes is valid."""
    recorder = McapRecorder(process=False)
    recorder.start(context(prep, tmp_path))
    writer = recorder.writer
    assert writer is not None
    assert isinstance(recorder.setup["view"]["desired_path"], np.ndarray)
    for rows in blocks(recorder.shapes, 20):  # the meshes chunk, the layouts' caches, NumPy's pools
        writer.block(rows, [])
    assert "desired_path" not in writer.view.setup and "desired_path" in recorder.setup["view"]
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for rows in blocks(recorder.shapes, 100, start=20):
            writer.block(rows, [])
        del rows  # the test's own last block
        gc.collect()
        kept = (tracemalloc.get_traced_memory()[0] - before) / 100
    finally:
        tracemalloc.stop()
    assert kept < 400, f"{kept:.0f} bytes retained per chunk"
    writer.close((stop_event(0.12, "completed"), {"status": "complete"}))
    with open(tmp_path / "run.mcap", "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics.chunk_count == 122  # the meshes, 120 blocks, the stop event
    assert summary.statistics.channel_message_counts[1] == 120 * BLOCK_ROWS


def chunks_by_entity(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk)
    return out


def test_rerun_file_recording_batches_segments_into_chunks_and_path_strips(prep, tmp_path):
    """A file-only Scene sends FLUSH_SEGMENTS segments per chunk of each signal entity and PATH_SEGMENTS per EE
    path strip (Rerun keeps every chunk's metadata in memory for the footer); every row and every path point
    is there, as in a scene that sends each segment (a live viewer's)."""
    recorder = RerunRecorder(process=False)
    recorder.start(context(prep, tmp_path))
    assert recorder.scene is not None
    recorder.scene.close(stop_event(0.0, "completed"))
    shapes = row_shapes(len(prep.parameter_names)) | {"V_s": (), "sigma_max": ()}
    segments = FLUSH_SEGMENTS + 3
    tables = {}
    for every in (0, 1):  # 0: the default (file only), 1: every segment (a live viewer)
        path = tmp_path / f"every{every}.rrd"
        scene = Scene(path, recorder.info, flush_every=every)
        for rows in blocks(shapes, segments):
            rows["V_s"], rows["sigma_max"] = np.abs(rows["V_s"]), 1.0 + np.abs(rows["sigma_max"])
            scene.segment(rows, [])
        scene.close(stop_event(segments - 1e-3, "completed"))
        tables[every] = chunks_by_entity(path)
    batched, each = tables[0], tables[1]
    joint = prep.robot.model.names[1]
    for entity in ("/tracking/position_mm", f"/torque/{joint}", f"/robot/joints/{joint}", "/tracking/lyapunov/V_s"):
        assert len(temporal(batched[entity])) == -(-segments // FLUSH_SEGMENTS), entity
        assert len(temporal(each[entity])) == segments, entity
        rows = [sum(c.num_rows for c in temporal(table[entity])) for table in (batched, each)]
        per_segment = BLOCK_ROWS if entity == "/tracking/position_mm" else BLOCK_ROWS // 10
    assert rows[0] == rows[1] == segments * per_segment
    paths = {name: sorted(e for e in table if e.startswith("/ee/actual/path/")) for name, table in tables.items()}
    assert paths[0] == [f"/ee/actual/path/{k:04d}" for k in range(0, segments, PATH_SEGMENTS)]
    assert paths[1] == [f"/ee/actual/path/{k:04d}" for k in range(segments)]
    # the same path: each strip starts where the one before ended
    drawn = [path_points([tables[i][e] for e in paths[i]]) for i in (0, 1)]
    assert drawn[0].shape == (segments * BLOCK_ROWS, 3)
    np.testing.assert_array_equal(drawn[0], drawn[1])
    signals = {name: sorted(e for e in table if "/path/" not in e) for name, table in tables.items()}
    assert signals[0] == signals[1]
    for entity in signals[0]:
        if entity != "/__properties":  # the recording's start time differs, by design
            assert entity_rows(batched[entity]) == entity_rows(each[entity]), entity


def path_points(strips: list[list]) -> np.ndarray:
    """The points of consecutive strips (each entity's chunks), the joint each repeats from the last left out."""
    out = []
    for i, chunks in enumerate(strips):
        batch = next(c for c in chunks if not c.is_static).to_record_batch()
        name = next(n for n in batch.schema.names if n.endswith("LineStrips3D:strips"))
        points = np.array(batch.column(name).to_pylist()[0][0], dtype=np.float32)
        out.append(points if i == 0 else points[1:])
    return np.vstack(out)


def temporal(chunks: list) -> list:
    return [c for c in chunks if not c.is_static]


def entity_rows(chunks: list) -> list[str]:
    """Every row of an entity's chunks as text, row ids left out, sorted."""
    out = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        keep = [name for name in batch.schema.names if name != "rerun.controls.RowId"]
        out += [repr(sorted(row.items())) for row in batch.select(keep).to_pylist()]
    return sorted(out)


def test_path_entities_written_with_numpy_are_protobufs_bytes():
    """The EE path entities the 3-D view writes by hand equal protobuf's serialization, bit for bit, for random
    paths of 1 to 5000 points, and for coordinates +0.0 (left out by protobuf), -0.0 and extreme magnitudes."""
    from darc_cli.recorders.foxglove_view import ACTUAL_RGBA, DESIRED_RGBA, SceneUpdate, path_entity, path_entity_bytes
    from darc_cli.recorders.protowire import length_delimited

    rng = np.random.default_rng(7)
    paths = [rng.standard_normal((n, 3)) for n in (1, 2, 101, 5000)]
    paths += [np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]), np.array([[-0.0, 1.0, 2.0]]),
              np.array([[1e-300, -5e300, np.pi]])]
    for points in paths:
        for rgba, t_ns in ((DESIRED_RGBA, 0), (ACTUAL_RGBA, 12_345_678_901)):
            expected = SceneUpdate(entities=[path_entity("ee/actual/path/000003", points, rgba, t_ns)])
            assert length_delimited(2, path_entity_bytes("ee/actual/path/000003", points, rgba, t_ns)) == \
                expected.SerializeToString()
