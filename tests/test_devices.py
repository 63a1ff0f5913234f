"""The CUDA path, tested on any machine: torch.cuda is replaced by fakes that record what the code asks of it.

Covers the CUDA RNG state in checkpoints, the device type in the run's identity, the deterministic settings,
GPU slots for parallel jobs, the staged replay buffer, SER-DA's sync-free K-means and the GPU smoke script.
"""

import json
import os
import threading
import time

import numpy as np
import pytest
import torch
from helpers import CONF, TINY, compose_config
from hydra import compose, initialize_config_dir

import rdr.run.lifecycle as lifecycle
import rdr.setup.devices as devices
from benchmarks import gpu_smoke
from rdr.algos.selective import memberships, minibatch_kmeans
from rdr.config.identity import RunDirectoryConflict, identity_of
from rdr.config.schema import Config
from rdr.setup.validation import ConfigError, resolve_device
from rdr.storage import checkpoint
from rdr.storage.buffer import ReplayBuffer

CUDA = torch.device("cuda")


def compose_hydra(*overrides: str):
    """The config with its hydra node, as a launch composes it."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


class FakeCuda:
    """`gpus` fake GPUs: one RNG state per GPU (a tensor), the current device, and a log of the calls."""

    def __init__(self, monkeypatch, gpus: int) -> None:
        self.states = {i: torch.tensor([100 + i], dtype=torch.uint8) for i in range(gpus)}
        self.current, self.calls = 0, []
        for name in ("is_available", "device_count", "current_device", "get_rng_state", "set_rng_state",
                     "set_device", "empty_cache", "is_initialized"):
            monkeypatch.setattr(torch.cuda, name, getattr(self, name))
        self.gpus = gpus

    def is_available(self) -> bool:
        return True

    def is_initialized(self) -> bool:
        return True

    def device_count(self) -> int:
        return self.gpus

    def current_device(self) -> int:
        return self.current

    def _index(self, device) -> int:
        index = torch.device(device).index
        return self.current if index is None else index

    def get_rng_state(self, device="cuda") -> torch.Tensor:
        return self.states[self._index(device)].clone()

    def set_rng_state(self, state, device="cuda") -> None:
        index = self._index(device)
        if index not in self.states:
            raise IndexError(f"no cuda:{index}")  # what torch.cuda.default_generators[index] raises
        self.calls.append(("set_rng_state", index, int(state[0])))
        self.states[index] = state.clone()

    def set_device(self, device) -> None:
        self.current = self._index(device)
        self.calls.append(("set_device", self.current))

    def empty_cache(self) -> None:
        self.calls.append(("empty_cache",))


def no_cuda_calls(monkeypatch) -> None:
    """A GPU host (CUDA available) on which any CUDA RNG call fails the test."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    for name in ("get_rng_state", "get_rng_state_all", "set_rng_state", "set_rng_state_all", "current_device"):
        monkeypatch.setattr(torch.cuda, name, lambda *a, **k: pytest.fail("a CPU run touched CUDA"))


# ----- 1. the CUDA RNG state in checkpoints ----------------------------------------------------------------
def test_a_cpu_run_on_a_gpu_host_saves_and_restores_rngs_without_cuda(monkeypatch):
    no_cuda_calls(monkeypatch)
    state = checkpoint.rng_states(torch.device("cpu"))
    assert state["cuda"] is None
    checkpoint.restore_rng_states(state, torch.device("cpu"))
    checkpoint.restore_rng_states({**state, "cuda": [torch.zeros(1, dtype=torch.uint8)] * 4}, torch.device("cpu"))


def test_only_the_runs_own_cuda_state_is_saved_and_it_is_restored_into_the_runs_device(monkeypatch):
    fake = FakeCuda(monkeypatch, 4)
    state = checkpoint.rng_states(torch.device("cuda", 1))
    assert int(state["cuda"][0]) == 101  # cuda:1's generator, no other
    fake_one = FakeCuda(monkeypatch, 1)  # requeued onto a node with one GPU: the run is now on cuda:0
    checkpoint.restore_rng_states(state, torch.device("cuda", 0))
    assert fake_one.calls == [("set_rng_state", 0, 101)]
    assert fake.calls == []


@pytest.mark.parametrize(("index", "restored"), [(0, 100), (1, 101), (3, 103)])
def test_an_old_checkpoint_with_every_gpus_state_restores_the_runs_index(monkeypatch, index, restored):
    """Written before rng_states took the device: a list of states, one per GPU of the writing node."""
    old = {**checkpoint.rng_states(torch.device("cpu")), "cuda": [torch.tensor([100 + i], dtype=torch.uint8)
                                                                   for i in range(4)]}
    fake = FakeCuda(monkeypatch, index + 1)  # a one-GPU view when index = 0
    checkpoint.restore_rng_states(old, torch.device("cuda", index))
    assert fake.calls == [("set_rng_state", index, restored)]


def test_an_old_checkpoint_without_the_runs_index_warns_and_goes_on(monkeypatch):
    old = {**checkpoint.rng_states(torch.device("cpu")), "cuda": [torch.tensor([100], dtype=torch.uint8)]}
    fake = FakeCuda(monkeypatch, 3)
    with pytest.warns(UserWarning, match="1 CUDA RNG state.*none for cuda:2.*not exact"):
        checkpoint.restore_rng_states(old, torch.device("cuda", 2))
    assert fake.calls == []


# ----- 2. the device type in the run's identity ----------------------------------------------------------------
def test_identity_holds_the_device_type_and_a_cpu_identity_is_as_before():
    cfg = compose_config(*TINY)
    config = lifecycle.to_config(cfg)
    cpu = identity_of(config, 2)
    assert "device_type" not in cpu and "device" not in cpu  # runs recorded before the key keep their identity
    assert identity_of(config, 2, "cuda") == {**cpu, "device_type": "cuda"}


@pytest.mark.parametrize(("stored_type", "requested"), [("cpu", "device=cuda"), ("cuda", "device=cpu")])
def test_resuming_or_skipping_across_cpu_and_cuda_is_refused(monkeypatch, tmp_path, stored_type, requested):
    FakeCuda(monkeypatch, 1)
    config = lifecycle.to_config(compose_config(*TINY))
    result = {"status": "completed", "final_return": 1.0, "algo": config.algo.name, "env": config.env.name,
              "beta": config.beta, "n_actors": 2, "seed": config.seed, "steps": config.budget.total_steps,
              "total_steps": config.budget.total_steps, "identity": identity_of(config, 2, stored_type)}
    (tmp_path / "result.json").write_text(json.dumps(result))
    want = "cuda" if stored_type == "cpu" else "cpu"
    with pytest.raises(RunDirectoryConflict, match=f"trained on {stored_type}; this launch would continue it on "
                                                   f"{want}.*device={stored_type}"):
        lifecycle.run(compose_config(*TINY, requested), tmp_path)
    assert json.loads((tmp_path / "result.json").read_text()) == result
    assert lifecycle.run(compose_config(*TINY, f"device={stored_type}"), tmp_path) == 1.0  # the same device: skipped


def test_cuda_is_refused_where_torch_sees_none(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="sees no CUDA device"):
        resolve_device("cuda")
    assert resolve_device("auto") == torch.device("cpu")


def test_a_cuda_index_beyond_the_visible_gpus_is_refused(monkeypatch):
    FakeCuda(monkeypatch, 2)
    assert resolve_device("auto") == CUDA and resolve_device("cuda:1") == torch.device("cuda", 1)
    with pytest.raises(ConfigError, match="device='cuda:2', but only 2 CUDA device"):
        resolve_device("cuda:2")


# ----- 3. determinism -----------------------------------------------------------------------------------------
def test_deterministic_cuda_settings_hold_inside_the_block_only():
    """Deterministic kernels, and with them inductor's deterministic mode for compile=true."""
    from torch._inductor import config as inductor

    assert not torch.are_deterministic_algorithms_enabled() and not inductor.deterministic
    with devices.deterministic_cuda():
        assert torch.are_deterministic_algorithms_enabled()
        assert torch.is_deterministic_algorithms_warn_only_enabled() and inductor.deterministic
    assert not torch.are_deterministic_algorithms_enabled() and not inductor.deterministic


def test_cublas_workspace_is_set_unless_the_user_set_it_or_cuda_started(monkeypatch):
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    devices.set_cublas_workspace()
    assert "CUBLAS_WORKSPACE_CONFIG" not in os.environ  # too late: cuBLAS may have started
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    devices.set_cublas_workspace()
    assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"
    monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", ":16:8")
    devices.set_cublas_workspace()
    assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":16:8"


def test_memberships_count_and_sum_exactly_as_bincount_and_index_add():
    gen = torch.Generator().manual_seed(0)
    points = torch.randint(-64, 64, (1024, 5), generator=gen).float() / 8  # dyadic: every sum exact in any order
    labels = torch.randint(0, 10, (1024,), generator=gen)
    labels[labels == 3] = 4  # an empty cluster
    members = memberships(labels, 10, torch.float32)
    assert torch.equal(members.sum(dim=0), torch.bincount(labels, minlength=10).float())
    assert torch.equal(members.T @ points, torch.zeros(10, 5).index_add_(0, labels, points))
    noisy = torch.randn(1024, 5, generator=gen)
    torch.testing.assert_close(memberships(labels, 10, torch.float32).T @ noisy,
                               torch.zeros(10, 5).index_add_(0, labels, noisy))


def test_minibatch_kmeans_matches_the_old_bincount_and_index_add_form():
    def old_form(x, centroids, iters, batch_size):
        centroids, seen = centroids.clone(), torch.zeros(len(centroids))
        for _ in range(iters):
            points = x[torch.randint(len(x), (batch_size,))]
            labels = torch.cdist(points, centroids).argmin(dim=1)
            counts = torch.bincount(labels, minlength=len(centroids)).float()
            sums = torch.zeros_like(centroids).index_add_(0, labels, points)
            seen += counts
            centroids += (counts / seen.clamp_min(1)).unsqueeze(1) * (sums / counts.clamp_min(1).unsqueeze(1)
                                                                      - centroids)
        return centroids

    x = torch.randint(-32, 32, (500, 3), generator=torch.Generator().manual_seed(1)).float()
    start = x[:4].clone()
    torch.manual_seed(5)
    new = minibatch_kmeans(x, start, iters=1, batch_size=64)
    torch.manual_seed(5)
    assert torch.equal(new, old_form(x, start, iters=1, batch_size=64))  # integer points: exact sums
    torch.manual_seed(5)
    new = minibatch_kmeans(x, start, iters=20, batch_size=64)
    torch.manual_seed(5)
    torch.testing.assert_close(new, old_form(x, start, iters=20, batch_size=64))


# ----- 4. one GPU per worker ----------------------------------------------------------------------------------
def test_slots_spread_jobs_over_the_gpus_and_cap_each_gpu(monkeypatch, tmp_path):
    FakeCuda(monkeypatch, 3)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    with devices.gpu_slot(2, tmp_path) as a, devices.gpu_slot(2, tmp_path) as b, devices.gpu_slot(2, tmp_path) as c:
        with devices.gpu_slot(2, tmp_path) as d, devices.gpu_slot(2, tmp_path) as e, \
                devices.gpu_slot(2, tmp_path) as f:
            assert [a, b, c, d, e, f] == [0, 1, 2, 0, 1, 2]  # worker k gets cuda:(k mod 3)
        with devices.gpu_slot(2, tmp_path) as again:
            assert again == 0  # the first freed slot is reused
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"gpu{g}.slot{s}.lock" for g in range(3) for s in (0, 1)]


def test_a_job_waits_while_every_slot_is_taken(monkeypatch, tmp_path, capsys):
    FakeCuda(monkeypatch, 1)
    monkeypatch.setattr(devices, "WAIT_S", 0.01)
    got = []
    with devices.gpu_slot(1, tmp_path):
        waiter = threading.Thread(target=lambda: got.append(devices.gpu_slot(1, tmp_path).__enter__()))
        waiter.start()
        time.sleep(0.2)
        assert got == []
    waiter.join(timeout=5)
    assert got == [0] and "all 1 GPU slots" in capsys.readouterr().out


def test_slot_names_follow_cuda_visible_devices(monkeypatch, tmp_path):
    """Two jobs that see different physical GPUs as cuda:0 do not share a slot."""
    FakeCuda(monkeypatch, 1)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "5")
    with devices.gpu_slot(1, tmp_path):
        monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "GPU-ab/c")
        with devices.gpu_slot(1, tmp_path) as other:
            assert other == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gpu5.slot0.lock", "gpuGPU-ab_c.slot0.lock"]


def test_placed_gives_a_cuda_run_a_slot_and_frees_its_memory_afterwards(monkeypatch, tmp_path):
    fake = FakeCuda(monkeypatch, 2)
    monkeypatch.setenv(devices.SLOT_DIR_ENV, str(tmp_path))
    with devices.placed(CUDA, 1) as first, devices.placed(CUDA, 1) as second:
        assert (first, second) == (torch.device("cuda", 0), torch.device("cuda", 1))
        assert torch.are_deterministic_algorithms_enabled()
    assert not torch.are_deterministic_algorithms_enabled()
    assert fake.calls == [("set_device", 0), ("set_device", 1), ("empty_cache",), ("empty_cache",)]
    with devices.placed(torch.device("cuda", 1), 1) as pinned:  # cuda:N takes no slot
        assert pinned == torch.device("cuda", 1)
    with devices.placed(torch.device("cpu"), 1) as cpu:
        assert cpu == torch.device("cpu") and not torch.are_deterministic_algorithms_enabled()


def test_local_launcher_jobs_are_capped_per_gpu(monkeypatch):
    monkeypatch.setattr(devices, "cpu_count", lambda: 16)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert devices.local_jobs("auto", 4) == 16
    FakeCuda(monkeypatch, 3)
    assert devices.local_jobs("auto", 4) == 12 and devices.local_jobs("cuda", 2) == 6
    assert devices.local_jobs("cuda:1", 2) == 2 and devices.local_jobs("cpu", 4) == 16
    assert devices.local_jobs("auto", 9) == 16
    assert Config.jobs_per_gpu == 4
    launcher = compose_hydra("launcher=local", "jobs_per_gpu=3").hydra.launcher
    assert launcher.n_jobs == 9  # conf/launcher/local.yaml asks rdr_local_jobs


def test_jobs_per_gpu_is_validated_and_is_no_part_of_the_identity():
    with pytest.raises(ConfigError, match="jobs_per_gpu=0: must be >= 1"):
        lifecycle.run(compose_config(*TINY, "jobs_per_gpu=0"), "unused")
    config = lifecycle.to_config(compose_config(*TINY, "jobs_per_gpu=2"))
    assert identity_of(config, 2) == identity_of(lifecycle.to_config(compose_config(*TINY)), 2)


# ----- 6. the staged replay buffer ----------------------------------------------------------------------------
@pytest.mark.parametrize(("capacity", "stage"), [(13, 6), (40, 6), (5, 8)])
def test_a_staged_buffer_holds_and_samples_exactly_what_a_direct_one_does(capacity, stage):
    """Staging rows in a small ring (CUDA's pinned ring, here on the CPU), read at irregular moments: after every
    read, the same data and the same minibatches as the plain buffer, across wraps of ring and buffer (and with
    more rows pending than the buffer holds)."""
    direct = ReplayBuffer(3, 2, capacity, torch.device("cpu"))
    staged = ReplayBuffer(3, 2, capacity, torch.device("cpu"), stage=stage)
    assert staged._stage is not None and direct._stage is None
    rng = np.random.default_rng(0)
    reads = set(rng.choice(100, 30, replace=False).tolist())
    for step in range(100):
        transition = (rng.normal(size=3), rng.uniform(-1, 1, 2), float(rng.normal()), rng.normal(size=3),
                      bool(rng.random() < 0.2))
        direct.add(*transition)
        staged.add(*transition)
        if step in reads:
            for key in ReplayBuffer.FIELDS:
                assert torch.equal(staged.data[key], direct.data[key]), (step, key)
            torch.manual_seed(step)
            a = direct.sample(2, 4)
            torch.manual_seed(step)
            b = staged.sample(2, 4)
            assert all(torch.equal(getattr(a, f), getattr(b, f)) for f in ReplayBuffer.FIELDS)
    assert (staged.ptr, staged.size) == (direct.ptr, direct.size) and staged._dirty == direct._dirty


def test_a_staging_ring_of_an_odd_size_is_refused():
    with pytest.raises(ValueError, match="stage=3"):
        ReplayBuffer(3, 2, 10, torch.device("cpu"), stage=3)


# ----- 7. the GPU smoke script --------------------------------------------------------------------------------
def test_gpu_smoke_without_cuda_says_so_and_exits_0(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert gpu_smoke.main(["--out", str(tmp_path / "report.json")]) == 0
    assert json.loads(capsys.readouterr().out) == {"cuda": False, "message": gpu_smoke.NO_CUDA}


def test_gpu_smoke_dry_run_on_cpu_checks_runs_resume_repeat_and_loading(tmp_path):
    out = tmp_path / "report.json"
    assert gpu_smoke.main(["--device", "cpu", "--steps", "30", "--algos", "darc", "--root", str(tmp_path / "runs"),
                           "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["ok"] and report["runs"]["algos"]["darc"]["status"] == "completed"
    assert report["resume"]["algos"]["darc"] == {"stopped_at": 20, "equal": True, "eval.csv": True,
                                                 "train.csv": True}
    assert report["repeat"]["equal"] and report["cross_device"]["agent_pt_on_cpu"]["on_cpu"]
    assert report["host_syncs"]["algos"]["darc"] == {"buffer_add_x20": None, "update_x5": None, "act_x5": None}
    assert "timings" not in report  # CUDA only
