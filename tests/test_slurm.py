"""The small test config through a real Slurm cluster (snakemake-executor-plugin-slurm).

Opt-in (``MSDOAS_SLURM_TEST=1``): it needs a running Slurm with ``sbatch``/``squeue`` on
PATH and ``/etc/slurm/slurm.conf``, which ``.ci/slurm-test`` installs, configures and starts
(and stops) on a throwaway machine. The artifacts must equal a local run's.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from conftest import PROJECT, SMALL_CONFIG, content_hashes

pytestmark = pytest.mark.skipif(
    os.environ.get("MSDOAS_SLURM_TEST") != "1" or shutil.which("sbatch") is None,
    reason="Slurm test is opt-in: run .ci/slurm-test (it installs and starts a one-node "
           "Slurm, then sets MSDOAS_SLURM_TEST=1)")


def test_the_small_config_through_slurm_equals_a_local_run(small_run, tmp_path):
    started = time.monotonic()
    command = [sys.executable, "-m", "snakemake", "-s", str(PROJECT / "Snakefile"),
               "--directory", str(tmp_path), "--profile", str(PROJECT / "profiles" / "slurm"),
               "--configfile", str(SMALL_CONFIG), "--jobs", "4",
               "--slurm-init-seconds-before-status-checks", "5", "all"]
    # From inside the working directory, as a user runs it: the plugin puts the profile's
    # relative slurm-logdir under the directory snakemake starts in.
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           cwd=tmp_path)
    try:
        output, _ = run.communicate(timeout=2400)
    except subprocess.TimeoutExpired:
        run.send_signal(signal.SIGINT)  # the slurm executor cancels its jobs on SIGINT
        output, _ = run.communicate(timeout=120)
        raise AssertionError(f"the Slurm run did not finish:\n{output[-3000:]}") from None
    assert run.returncode == 0, output[-4000:]
    wall = time.monotonic() - started
    print(f"\nsmall config through Slurm: {wall:.0f} s wall")
    submitted = output.count("has been submitted with SLURM jobid")
    assert submitted > 50, output[-2000:]  # every job went through sbatch, none ran locally
    # Slurm's own job logs go under results/logs/slurm (the profile's slurm-logdir); the
    # plugin deletes those of successful jobs, so check where they were announced.
    assert f"(log: {tmp_path}/results/logs/slurm/rule_" in output
    local, remote = content_hashes(small_run / "results"), content_hashes(tmp_path / "results")
    assert sorted(local) == sorted(remote)
    different = [name for name in local if local[name] != remote[name]]
    assert not different, f"Slurm artifacts differ from the local run: {different}"
