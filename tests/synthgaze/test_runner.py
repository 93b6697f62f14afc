"""Runner: scene choice, splits, retries, determinism across worker counts, extension and
resume after a hard kill (byte for byte against an uninterrupted run)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gfie import annotations as gfie_annotations
from gfie import extras, frame_files, layout
from synthgaze.make import maker as make_maker
from synthgaze.run import local, scheduling
from synthgaze.run.settings import GeneratorConfig
from synthgaze.scenes import spec
from synthgaze.seeding import SPLITS, split_schedule
from tests.conftest import TINY_ARGS, hash_tree, make_tiny

REPO = Path(__file__).resolve().parents[2]


def _frame_files(hashes: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in hashes.items() if k.split("/")[0] in layout.FRAME_DIRS}


def test_every_split_sees_every_family():
    names = ["a", "b", "c"]
    slots = split_schedule(5000)
    seen = {s: {spec.spec_name_for(x, names) for x in slots if x.split == s} for s in SPLITS}
    assert seen == {s: set(names) for s in SPLITS}
    first = {s: spec.spec_name_for(next(x for x in slots if x.split == s), names) for s in SPLITS}
    assert first == {"train": "a", "valid": "b", "test": "c"}
    # Frames of one layout always share its family.
    by_scene = {}
    for x in slots:
        by_scene.setdefault(x.scene_id, set()).add(spec.spec_name_for(x, names))
    assert all(len(v) == 1 for v in by_scene.values())


def test_splits_present_and_disjoint(tiny_dataset):
    scenes, persons = {}, {}
    for split in SPLITS:
        _, rows = gfie_annotations.read_annotation(tiny_dataset / layout.annotation_file(split))
        assert rows, f"split {split} is empty"
        scenes[split] = {int(r["scene_id"]) for r in rows}
        persons[split] = {int(r["person_id"]) for r in rows}
        code = SPLITS.index(split)
        assert all(s % 3 == code for s in scenes[split]) and all(p % 3 == code for p in persons[split])
    for a in SPLITS:
        for b in SPLITS:
            if a < b:
                assert not scenes[a] & scenes[b] and not persons[a] & persons[b]
    counts = {s: len(list((tiny_dataset / "extras" / s).rglob("*.json"))) for s in SPLITS}
    expected = {s: sum(1 for x in split_schedule(40) if x.split == s) for s in SPLITS}
    assert counts == expected
    families = {extras.read_extras(r.extras)["scene_family"] for r in layout.scan_frames(tiny_dataset)}
    assert len(families) >= 2


def test_byte_identical_whatever_the_worker_count(tmp_path, tiny_hashes):
    out = make_tiny(tmp_path / "w2", workers=2)
    assert hash_tree(out) == tiny_hashes


def test_larger_n_extends_without_touching_existing_frames(tmp_path, tiny_hashes):
    out = make_tiny(tmp_path / "d", n=17)
    first = _frame_files(hash_tree(out))
    assert len([k for k in first if k.startswith("extras/")]) == 17
    make_tiny(out, n=40)
    after = hash_tree(out)
    assert {k: after[k] for k in first} == first
    assert after == tiny_hashes


def test_smaller_n_changes_nothing(tmp_path, tiny_dataset, tiny_hashes):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    make_tiny(out, n=5)
    assert hash_tree(out) == tiny_hashes


def test_resume_after_sigkill_is_byte_identical(tmp_path, tiny_dataset, tiny_hashes):
    out = tmp_path / "killed"
    cmd = [sys.executable, str(REPO / "generate.py"), *TINY_ARGS, "--out", str(out), "--workers", "2", "-q"]
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(out.glob("extras/*/*/*.json"))) >= 4:
            break
        time.sleep(0.01)
    assert proc.poll() is None, f"generate.py ended before it could be killed: {proc.stderr.read()!r}"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    done = layout.scan_frames(out)
    assert 4 <= len(done) < 40
    # Damage it further: a frame whose depth vanished, and a stale temporary file.
    victim = done[0]
    layout.frame_paths(out, victim.split, victim.scene_id, victim.frame_id).depth.unlink()
    stale = out / "rgb" / "train" / "scene0" / ".0099.jpg.12345.tmp"
    stale.parent.mkdir(parents=True, exist_ok=True)
    stale.write_bytes(b"partial")
    make_tiny(out, n=40)
    assert hash_tree(out) == tiny_hashes


def test_resampling_on_failed_checks_is_deterministic(tmp_path, monkeypatch):
    from synthgaze.make import labels
    from synthgaze.make import maker as make_maker
    from synthgaze.scenes import spec

    calls = []

    def fail_first_attempt_of_frame_2(frame, result, lab):
        calls.append(frame.index)
        if frame.index == 2 and calls.count(2) == 1:
            return ["synthetic failure", "warning: ignored"]
        return ["warning: warnings never reject a frame"]

    monkeypatch.setattr(labels, "check_frame", fail_first_attempt_of_frame_2)
    # format 3's behaviour: its frame 2 passes the written checks at attempt 1 (the balanced
    # behaviour's attempt 1 is a frame the written checks resample once more)
    config = GeneratorConfig(n=4, out=tmp_path / "d", workers=1, persons=(1, 2), width=160, height=90,
                             behaviour="v3")
    specs = config.apply_to_specs(spec.resolve_specs("all"))
    slots = split_schedule(4)
    with make_maker.FrameMaker(config, specs) as maker:
        made = maker.make(slots[2])
        assert made.attempt == 1 and made.rejections == [["synthetic failure"]]
        assert made.labels.extras["attempt"] == 1
        again = maker.make(slots[2])  # the check passes at once now: attempt 0 is a different frame
        assert again.attempt == 0

    monkeypatch.setattr(labels, "check_frame", lambda frame, result, lab: ["head box empty"])
    config = GeneratorConfig(n=4, out=tmp_path / "e", workers=1, width=160, height=90, max_attempts=3)
    with make_maker.FrameMaker(config, specs) as maker, pytest.raises(make_maker.GenerationError) as e:
        maker.make(slots[0])
    assert "3 attempts" in str(e.value) and "head box empty" in str(e.value)


def test_layout_chunks_keep_layouts_together_and_shrink():
    slots = split_schedule(200)  # frames_per_scene 25: 8 layouts of 25 or fewer frames
    chunks = list(scheduling.layout_chunks(slots, 2))
    assert sorted(s.index for c in chunks for s in c) == list(range(200))  # every slot once
    assert all(len({(s.split, s.scene_id) for s in c}) == 1 for c in chunks)  # one layout each
    # A chunk is at most a quarter (2 workers) of what was left: 200 -> 25 (a whole layout), ...
    left = 200
    for c in chunks:
        assert len(c) <= -(-left // 4)
        left -= len(c)
    assert len(chunks[0]) == 25 and len(chunks[-1]) == 1
    assert [len(c) for c in scheduling.layout_chunks(slots[:3], 1)] == [2, 1]  # one layout (train 0): 3 -> 2, 1


def test_short_runs_spawn_fewer_workers():
    assert local.POOL_FRAMES_PER_WORKER == 16
    assert [local.processes_for(n, 2) for n in (1, 2, 15, 16, 40, 5000)] == [1, 1, 1, 2, 2, 2]
    assert [local.processes_for(n, 8) for n in (15, 16, 47, 48, 5000)] == [1, 2, 3, 4, 8]
    assert local.processes_for(100, 1) == 1


def test_llvmpipe_threads_never_oversubscribe():
    assert local.llvmpipe_threads(1, cores=2) == 2
    assert local.llvmpipe_threads(2, cores=2) == 1
    assert local.llvmpipe_threads(3, cores=2) == 1
    assert local.llvmpipe_threads(4, cores=16) == 4


def test_same_frame_same_pixels_every_time(tmp_path):
    """A frame's pixels must not depend on the process or on what was rendered before (a light
    or draw order taken from a set of objects once broke this, by float rounding)."""
    import hashlib

    config = GeneratorConfig(n=1, out=tmp_path, workers=1, persons=(1, 3))  # 640x360: enough pixels to tell
    specs = spec.resolve_specs("all")
    slots = split_schedule(7)
    with make_maker.FrameMaker(config, specs) as maker:
        frame = maker.make(slots[0]).frame
        maker.make(slots[6])  # another frame in between
        digests = {hashlib.sha256(maker.renderer.render(frame).rgb.tobytes()).hexdigest() for _ in range(8)}
    assert len(digests) == 1


def _sigint_handler(queue) -> None:
    import signal as sig

    queue.put(sig.getsignal(sig.SIGINT) == sig.SIG_IGN)


def test_workers_ignore_ctrl_c_from_their_first_moment(ctrl_c_delivered):
    # A process spawned inside the block ignores SIGINT before any of its code runs (a Ctrl-C to
    # the process group while a worker still imports must not kill it); outside, nothing changes.
    import multiprocessing as mp
    import signal as sig

    ctx = mp.get_context("spawn")
    before = sig.getsignal(sig.SIGINT)
    results = []
    for ignored in (True, False):
        queue = ctx.Queue()
        proc = ctx.Process(target=_sigint_handler, args=(queue,))
        if ignored:
            with local._sigint_ignored():
                proc.start()
        else:
            proc.start()
        results.append(queue.get(timeout=60))
        proc.join(timeout=60)
    assert results == [True, False]
    assert sig.getsignal(sig.SIGINT) == before


def test_deferred_signals_wait_for_a_safe_point(ctrl_c_delivered):
    """Ctrl-C inside the frame loop is only recorded, and raised where check() is called."""
    with scheduling.DeferredSignals() as signals:
        signal.raise_signal(signal.SIGINT)
        reached = True  # no KeyboardInterrupt here
        with pytest.raises(KeyboardInterrupt):
            signals.check()
        signals.check()  # handled once
    assert reached
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with pytest.raises(KeyboardInterrupt), scheduling.DeferredSignals():
        signal.raise_signal(signal.SIGINT)  # not checked before the end: raised on leaving


def _tiny_config(out: Path, n: int = 40) -> GeneratorConfig:
    return GeneratorConfig(n=n, out=out, seed=0, workers=1, persons=(1, 2), width=160, height=90)


@pytest.mark.parametrize("stop_after,how", [(2, "stop"), (3, "raise")])
def test_produce_many_stops_between_frames_with_every_made_frame_written(stop_after, how, tmp_path,
                                                                           tiny_hashes):
    """``between`` is called after each frame is made: True stops the sequence there, an
    exception (a deferred Ctrl-C) ends it; either way the frames made are on disk, whole and as
    an uninterrupted run writes them, and no frame beyond them was started."""
    slots = split_schedule(40)[:6]
    out = tmp_path / how
    calls = []

    def between():
        calls.append(1)
        if len(calls) == stop_after:
            if how == "raise":
                raise KeyboardInterrupt
            return True
        return None

    with make_maker.FrameMaker(_tiny_config(out), spec.resolve_specs("all")) as maker:
        if how == "raise":
            with pytest.raises(KeyboardInterrupt):
                list(maker.produce_many(slots, between=between))
        else:
            assert [o.index for o in maker.produce_many(slots, between=between)] == [0, 1]
    written = layout.scan_frames(out)
    assert len(calls) == stop_after and len(written) == stop_after
    hashes = hash_tree(out)
    assert hashes == {k: tiny_hashes[k] for k in hashes}  # whole, and as an uninterrupted run wrote them
    assert len(hashes) == 4 * stop_after  # rgb, depth, mask, extras: no temporaries left
    for rec in written:
        assert frame_files.verify_frame(layout.frame_paths(out, rec.split, rec.scene_id, rec.frame_id)) == []


def test_a_worker_stops_its_chunk_when_asked(tmp_path, monkeypatch):
    """A pool worker's task ends after the frame it is making once the parent sets the stop
    event (so Ctrl-C does not wait for whole chunks), and makes nothing once it is set."""
    import multiprocessing as mp

    stop = mp.get_context("spawn").Event()
    with make_maker.FrameMaker(_tiny_config(tmp_path / "d"), spec.resolve_specs("all")) as maker:
        monkeypatch.setattr(local, "_worker", {"maker": maker, "stop": stop})  # as _init_worker leaves it
        made = []
        real = maker.make

        def make(slot):
            made.append(slot.index)
            if len(made) == 2:
                stop.set()
            return real(slot)

        maker.make = make
        assert [o.index for o in local._work(split_schedule(40)[:6])] == [0, 1]
        assert made == [0, 1] and local._work(split_schedule(40)[6:8]) == []
    assert len(layout.scan_frames(tmp_path / "d")) == 2
