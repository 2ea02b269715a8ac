"""Training gives the same model files whatever the machine's BLAS and threading settings: two fresh
processes with the CPU features MKL may use, the OpenMP/MKL/OpenBLAS thread counts and OpenBLAS's
kernels varied (the ways another x86-64 CPU differs that can be simulated on one; see
docs/model_experiments.md, "Reproducible training")."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import CMU, TRAIN_SKIP, need

pytestmark = pytest.mark.train

# Two machines as far apart as the environment can make them on one CPU.
MACHINES = (
    {"MKL_ENABLE_INSTRUCTIONS": "SSE4_2", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
     "OPENBLAS_NUM_THREADS": "1", "OPENBLAS_CORETYPE": "Prescott"},
    {"MKL_ENABLE_INSTRUCTIONS": "AVX2", "OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2",
     "OPENBLAS_NUM_THREADS": "2"},
)
PINNED = ("MKL_CBWR", "MKL_DYNAMIC", "ATEN_CPU_CAPABILITY")  # what training sets unless given
# Both models, pinned as `mocapfilter train` pins them, on two whole takes.
SCRIPT = """
import hashlib, json, sys
from mocapfilter.daemon.cli import pin_training
pin_training()
from mocapfilter.models.training.data import load_takes
from mocapfilter.models.training.export import to_onnx
from mocapfilter.models.training.train import TrainConfig, train_default, train_paper
from mocapfilter.models.training.trainrun import QUICK
cfg = TrainConfig(**(QUICK | dict(default_epochs=2, batch=256, max_frames_per_take=0)))
takes = load_takes(sys.argv[1], ["07"])[:2]
nets = {"paper": train_paper(takes, cfg, progress=False)[:2],
        "default": train_default(takes, cfg, progress=False)[:2]}
print(json.dumps({f"{name}/{stage}": hashlib.sha256(to_onnx(net, {}).SerializeToString()).hexdigest()
                  for name, pair in nets.items() for stage, net in zip(("gap", "noise"), pair)}))
"""


def _train(machine: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in PINNED and k not in machine}
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(need(CMU))], env=env | machine,
                          check=True, capture_output=True, text=True, timeout=300)
    return json.loads(done.stdout)


def test_training_gives_the_same_files_with_other_blas_and_thread_settings():
    first, second = (_train(machine) for machine in MACHINES)
    assert len(first) == 4 and first == second
    torch = pytest.importorskip("torch", reason=TRAIN_SKIP)
    if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512"):
        # torch's AVX2 kernels (what it picks by itself on an AVX2 CPU, given here as a user's
        # override, which wins) make other files: the pinned kernels are what keeps them equal
        assert _train(MACHINES[1] | {"ATEN_CPU_CAPABILITY": "avx2"}) != first
