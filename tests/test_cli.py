"""`./kagemusha VERB` as a user runs it: exit codes and messages."""
import json
import subprocess
import sys


def run(repo_root, *args):
    return subprocess.run([sys.executable, str(repo_root / "kagemusha"), *map(str, args)],
                          capture_output=True, text=True, cwd=repo_root, timeout=600)


def test_missing_video_is_a_clear_error(repo_root, native, tmp_path):
    r = run(repo_root, "silhouettes", tmp_path / "nope.mp4", "-o", tmp_path / "take")
    assert r.returncode == 2
    assert "does not exist" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "take").exists()


def test_truncated_video_is_reported(repo_root, native, shared_data, tmp_path):
    data = (shared_data / "videos" / "sports2d_demo4_walk_side.mp4").read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    r = run(repo_root, "silhouettes", cut, "-o", tmp_path / "take")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "take").exists()


def test_bad_frame_range(repo_root, native, shared_data, tmp_path):
    r = run(repo_root, "silhouettes", shared_data / "videos" / "sports2d_demo3_run_side.mp4",
            "-o", tmp_path / "take", "--frames", "40:90")
    assert r.returncode == 2 and "outside the clip" in r.stderr


def test_silhouettes_then_info(repo_root, native, shared_data, tmp_path):
    video = shared_data / "videos" / "sports2d_demo3_run_side.mp4"
    r = run(repo_root, "silhouettes", video, "-o", tmp_path / "take", "--frames", "0:20", "-q")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["frames"] == 20
    info = run(repo_root, "info", tmp_path / "take")
    assert info.returncode == 0, info.stderr
    summary = json.loads(info.stdout)
    assert summary["frames"] == 20 and summary["frame_range"] == [0, 20]
    assert "silhouettes" in summary["stages"] and summary["stages"]["silhouettes"]["seconds"] > 0
    assert run(repo_root, "validate", tmp_path / "take").returncode == 0
    sheet = run(repo_root, "contact-sheet", tmp_path / "take", "-o", tmp_path / "sheet.png", "--tiles", "4")
    assert sheet.returncode == 0 and (tmp_path / "sheet.png").stat().st_size > 1000


def test_info_on_something_that_is_not_a_take(repo_root, native, tmp_path):
    r = run(repo_root, "info", tmp_path)
    assert r.returncode == 2 and "not a kagemusha take" in r.stderr
