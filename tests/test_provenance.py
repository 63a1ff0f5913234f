"""Provenance in result.json: the code's commit and uncommitted changes, the interpreter, the host, SLURM ids."""

import hashlib
import platform
import socket
import subprocess

from rdr.storage.records import git_changes, git_commit, provenance


def git(repo, *args: str) -> bytes:
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True).stdout


def make_repo(path):
    git(path, "init", "-q")
    (path / "code.py").write_text("x = 1\n")
    git(path, "add", "code.py")
    git(path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "first")
    return path


def test_a_clean_checkout_has_no_changes_and_its_commit(tmp_path):
    repo = make_repo(tmp_path)
    assert git_changes(repo) == {"git_dirty": False, "git_diff_sha256": None, "git_untracked": 0}
    assert git_commit(repo) == git(repo, "rev-parse", "HEAD").decode().strip()


def test_uncommitted_edits_are_flagged_and_hashed_by_their_diff(tmp_path):
    repo = make_repo(tmp_path)
    (repo / "code.py").write_text("x = 2\n")
    first = git_changes(repo)
    expected = hashlib.sha256(git(repo, "diff", "--binary", "HEAD")).hexdigest()
    assert first == {"git_dirty": True, "git_diff_sha256": expected, "git_untracked": 0}
    git(repo, "add", "code.py")  # staged changes are changes too, with the same diff against HEAD
    assert git_changes(repo)["git_diff_sha256"] == expected
    (repo / "code.py").write_text("x = 3\n")
    assert git_changes(repo)["git_diff_sha256"] not in (expected, None)


def test_an_untracked_file_makes_the_tree_dirty_without_a_diff(tmp_path):
    repo = make_repo(tmp_path)
    (repo / "new.py").write_text("y = 1\n")
    assert git_changes(repo) == {"git_dirty": True, "git_diff_sha256": None, "git_untracked": 1}


def test_outside_a_checkout_everything_git_is_unknown(tmp_path):
    assert git_changes(tmp_path) == {"git_dirty": None, "git_diff_sha256": None, "git_untracked": None}
    assert git_commit(tmp_path) is None


def test_provenance_names_interpreter_host_and_slurm_ids(monkeypatch):
    for var in ("SLURM_JOB_ID", "SLURM_ARRAY_JOB_ID", "SLURM_ARRAY_TASK_ID", "SLURM_RESTART_COUNT"):
        monkeypatch.delenv(var, raising=False)
    plain = provenance()
    assert plain["slurm"] is None
    assert plain["python"] == platform.python_version() and plain["hostname"] == socket.gethostname()
    assert plain["platform"] == platform.platform() and plain["versions"]["torch"]
    monkeypatch.setenv("SLURM_JOB_ID", "1234")
    monkeypatch.setenv("SLURM_ARRAY_JOB_ID", "1200")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "7")
    assert provenance()["slurm"] == {"job_id": "1234", "array_job_id": "1200", "array_task_id": "7"}
