from __future__ import annotations

import threading
import time
from pathlib import Path

from capture2mesh.batch import executors
from capture2mesh.batch.tasks import SegmentResult, SegmentTask, plan_segments
from capture2mesh.engine.pipeline import load_preset


def _task(tmp_path: Path, name: str) -> SegmentTask:
    return SegmentTask(source=tmp_path / f"{name}.mp4", workdir=tmp_path / name, preset="preview",
                       overrides=(), until="train", threads=1, log=tmp_path / f"{name}.log")


def _recording_segment(spans: list, lock: threading.Lock):
    def fake(task: SegmentTask, on_start=None) -> SegmentResult:
        begin = time.monotonic()
        time.sleep(0.2)
        with lock:
            spans.append((task.env.get("CUDA_VISIBLE_DEVICES"), begin, time.monotonic()))
        return SegmentResult(0, [], None, 0.2)
    return fake


def _run_two_gpu_segments(monkeypatch, tmp_path, gpus: int) -> list:
    spans: list = []
    monkeypatch.setattr(executors, "run_segment", _recording_segment(spans, threading.Lock()))
    executor = executors.LocalExecutor(gpus=gpus)
    threads = [threading.Thread(target=executor.run, args=(_task(tmp_path, n), True)) for n in "ab"]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return sorted(spans, key=lambda span: span[1])


def test_one_training_per_gpu(monkeypatch, tmp_path):
    (first, _, first_end), (second, second_begin, _) = _run_two_gpu_segments(monkeypatch, tmp_path, gpus=1)
    assert first == second == "0"
    assert second_begin >= first_end  # the second waited for the GPU


def test_two_gpus_train_two_captures_at_once(monkeypatch, tmp_path):
    (first, _, first_end), (second, second_begin, _) = _run_two_gpu_segments(monkeypatch, tmp_path, gpus=2)
    assert {first, second} == {"0", "1"}
    assert second_begin < first_end


def test_cancelled_executor_starts_nothing(monkeypatch, tmp_path):
    spans: list = []
    monkeypatch.setattr(executors, "run_segment", _recording_segment(spans, threading.Lock()))
    executor = executors.LocalExecutor(gpus=0)
    executor.cancel()
    result = executor.run(_task(tmp_path, "a"), False)
    assert result.interrupted and spans == []


def test_segments_split_around_the_gpu_stage_only_when_there_are_gpus():
    configured = load_preset("preview").configure({})
    assert [s.stages for s in plan_segments(configured, split_gpu_stages=False)] == [
        tuple(item.name for item in configured)]
    split = plan_segments(configured, split_gpu_stages=True)
    assert [(s.stages, s.gpu) for s in split] == [
        (("frames", "poses", "normalize", "scale"), False), (("train",), True),
        (("extract", "cleanup", "bake", "export"), False)]


class _FailingExecutor:
    name = "fake"

    def __init__(self, returncode: int):
        self.returncode = returncode

    def run(self, task, gpu):
        return SegmentResult(self.returncode, [{"stage": "frames", "state": "ran", "figures": {"kept": 3}}],
                             "Stage 'poses' failed: too few matches. Film more slowly.", 0.1)

    def cancel(self):
        pass


def _plan():
    from capture2mesh.batch.driver import BatchPlan

    configured = load_preset("preview").configure({})
    return BatchPlan(preset="preview", overrides=(), segments=plan_segments(configured, False),
                     products={".glb": ("export", "model.glb")}, threads=1)


def test_a_failed_capture_reports_its_stage_and_leaves_no_stale_product(tmp_path):
    from capture2mesh.batch.discover import Capture
    from capture2mesh.batch.driver import process_capture

    (tmp_path / "toy.glb").write_bytes(b"an older result")
    result = process_capture(Capture("toy", tmp_path / "toy.mp4", "video"), _plan(), _FailingExecutor(1), tmp_path)
    assert result.status == "failed" and result.failed_stage == "poses" and "too few matches" in result.error
    assert result.stages[0]["figures"] == {"kept": 3} and not (tmp_path / "toy.glb").exists()


def test_an_interrupted_capture_keeps_its_earlier_product(tmp_path):
    from capture2mesh.batch.discover import Capture
    from capture2mesh.batch.driver import process_capture

    (tmp_path / "toy.glb").write_bytes(b"an older result")
    result = process_capture(Capture("toy", tmp_path / "toy.mp4", "video"), _plan(), _FailingExecutor(130), tmp_path)
    assert result.status == "interrupted" and (tmp_path / "toy.glb").exists()


def test_the_error_paragraph_is_taken_from_the_cli_output():
    from capture2mesh.batch.tasks import _error_paragraph

    assert _error_paragraph("noise\nerror Cannot read x.mp4 as a video. Pass an mp4.\n") == \
        "Cannot read x.mp4 as a video. Pass an mp4."
    assert _error_paragraph("Segmentation fault\n") == "Segmentation fault"


def test_each_stage_is_recorded_once_when_the_gpu_stage_runs_in_its_own_segment(tmp_path):
    from capture2mesh.batch.discover import Capture
    from capture2mesh.batch.driver import BatchPlan, process_capture

    configured = load_preset("preview").configure({})
    names = [item.name for item in configured]

    class Recording:
        name = "fake"

        def run(self, task, gpu):  # like `run --until`: every stage up to the segment's last
            upto = names[:names.index(task.until) + 1]
            return SegmentResult(0 if task.until != "train" else 1,
                                 [{"stage": s, "state": "cached", "figures": {}} for s in upto], "broke", 0.1)

        def cancel(self):
            pass

    plan = BatchPlan(preset="preview", overrides=(), segments=plan_segments(configured, True),
                     products={".glb": ("export", "model.glb")}, threads=1)
    result = process_capture(Capture("toy", tmp_path / "toy.mp4", "video"), plan, Recording(), tmp_path)
    assert [row["stage"] for row in result.stages] == ["frames", "poses", "normalize", "scale", "train"]
    assert result.status == "failed" and result.failed_stage == "train"


def test_a_lost_node_is_recorded_by_its_id_and_the_first_sentence_of_rays_message():
    class NodeDiedError(Exception):
        pass

    lost = executors._lost_node(NodeDiedError("Task failed because the node it was running on is dead. Node IP: "
                                              "127.0.0.1, node ID: 20ba48c1. This can happen if the node was …"),
                                died={"ffff0000"})
    assert lost == {"node": "20ba48c1",
                    "error": "NodeDiedError: Task failed because the node it was running on is dead"}
    # A message that names no node: the one node that died while the task ran is the one lost.
    unnamed = NodeDiedError("The worker died unexpectedly while executing this task.")
    assert executors._lost_node(unnamed, died={"ffff0000"})["node"] == "ffff0000"
    assert executors._lost_node(unnamed, died={"ffff0000", "eeee0000"})["node"] is None  # which one: unknown
