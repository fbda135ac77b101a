"""Several processes on JAX's own distributed runtime: start them on one host, or join one on each host.

  python -m bench.distributed -n 2 -- python -m bench.scaling reflex --json out/scaling_2proc.json
  python -m bench.distributed -n 2 --device-each -- python -m bench.scaling trials   # one GPU a process

The launcher (one host) picks a free port on the loopback address, sets ``JAX_COORDINATOR_ADDRESS``
(read by ``jax.distributed.initialize`` itself), ``TECTUM_NUM_PROCESSES`` and ``TECTUM_PROCESS_ID`` for
each copy of the command, and waits for them all; if one fails the others are stopped, and the exit
status is the first failure's. With ``--device-each`` process ``p`` sees local device ``p`` only
(``JAX_LOCAL_DEVICE_IDS``, read by JAX): one process a GPU.

Across hosts there is no launcher to run: start the same command on every host with
``JAX_COORDINATOR_ADDRESS=<host 0>:<port> TECTUM_NUM_PROCESSES=<hosts> TECTUM_PROCESS_ID=<rank>``
(or under Slurm / Open MPI, where ``jax.distributed.initialize()`` reads its own variables; set
``TECTUM_DISTRIBUTED=auto``). The benchmark programs call ``initialize()`` first.
"""
from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time

__all__ = ["initialize", "launch", "main"]


def initialize() -> bool:
    """``jax.distributed.initialize`` from the environment, before any other JAX call; True if this
    is one process of several.

    ``TECTUM_NUM_PROCESSES`` > 1 (with ``TECTUM_PROCESS_ID`` and ``JAX_COORDINATOR_ADDRESS``), or
    ``TECTUM_DISTRIBUTED=auto`` (JAX's cluster detection: Slurm, Open MPI, TPU pods). Nothing set: one
    process, nothing done.
    """
    import jax

    n = int(os.environ.get("TECTUM_NUM_PROCESSES", "1"))
    if os.environ.get("TECTUM_DISTRIBUTED") == "auto":
        jax.distributed.initialize()
    elif n > 1:
        if "JAX_COORDINATOR_ADDRESS" not in os.environ or "TECTUM_PROCESS_ID" not in os.environ:
            raise ValueError("TECTUM_NUM_PROCESSES > 1 needs JAX_COORDINATOR_ADDRESS and TECTUM_PROCESS_ID")
        jax.distributed.initialize(os.environ["JAX_COORDINATOR_ADDRESS"], n, int(os.environ["TECTUM_PROCESS_ID"]))
    else:
        return False
    sys.excepthook = _exit_at_once
    return jax.process_count() > 1


def _exit_at_once(kind, value, tb):
    """An uncaught error ends this process now: a normal exit would wait at the runtime's shutdown
    barrier for the other processes (minutes) before anyone learns of the failure."""
    sys.__excepthook__(kind, value, tb)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(command: list[str], n: int, device_each: bool = False, timeout: float | None = None,
           env: dict | None = None) -> int:
    """Run ``n`` copies of ``command`` as one distributed job on this host; the exit status (0 when
    every process succeeded, else the first failure's; 124 on ``timeout`` seconds)."""
    if n < 1:
        raise ValueError(f"need at least one process, got {n}")
    address = f"127.0.0.1:{_free_port()}"
    procs = []
    for p in range(n):
        e = dict(os.environ if env is None else env, JAX_COORDINATOR_ADDRESS=address,
                 TECTUM_NUM_PROCESSES=str(n), TECTUM_PROCESS_ID=str(p))
        if device_each:
            e["JAX_LOCAL_DEVICE_IDS"] = str(p)
        procs.append(subprocess.Popen(command, env=e, start_new_session=True))
    deadline = None if timeout is None else time.monotonic() + timeout
    status = 0
    try:
        while any(p.poll() is None for p in procs):
            failed = [p.returncode for p in procs if p.returncode not in (None, 0)]
            if failed or (deadline is not None and time.monotonic() > deadline):
                status = failed[0] if failed else 124
                break
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    return status or next((p.returncode for p in procs if p.returncode), 0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.distributed", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-n", "--processes", type=int, default=2)
    p.add_argument("--device-each", action="store_true", help="process p sees local device p only")
    p.add_argument("--timeout", type=float, default=None, help="seconds before every process is stopped")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command every process runs")
    a = p.parse_args(argv)
    cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not cmd:
        p.error("give the command after --")
    return launch(cmd, a.processes, a.device_each, a.timeout)


if __name__ == "__main__":
    sys.exit(main())
