"""A warm SuperExec: each ClientApp a fresh process, forked from one that has already loaded it.

A SuperNode hands every message to a new ``flwr-clientapp`` process, which
imports flwr, torch and the app, and builds the node before it can work:
most of a message's CPU goes to that start-up (docs/flower.md). Run with
``--isolation process``, the SuperNode leaves the launching to a SuperExec
started beside it; this
one imports the modules named by ``--preload``, calls ``--warm-up`` once,
then runs Flower's own SuperExec loop (``run_superexec``) with an executor
that forks a child per task and runs Flower's ``run_clientapp`` in it. The
child is still a process of its own per message (its node state comes from
the state-dir checkpoint as before) that exits when its task is done.

    python -m federation.flower.warm --runtime-api-address 127.0.0.1:9094 --insecure \\
        --path scripts/flower_app --preload federation.flower.client_app skyfed_nodes \\
        --warm-up skyfed_nodes:warm_up

Restart it (with its SuperNode) after changing the preloaded code: a child
uses the modules its parent loaded, not the copy in the run's FAB. flwr
1.42's SuperExec builds its executor through a module-level
``get_executor``; :func:`main` replaces it for this process only (the flwr
pin in pyproject.toml keeps that name; tests/test_flower.py fails if it
moves).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from flwr.supercore.constant import TaskType
from flwr.supercore.superexec import run_superexec as _superexec
from flwr.supercore.superexec.executor import ExecutionSpec, LaunchResult
from flwr.supercore.tls import validate_and_resolve_root_certificates

__all__ = ["ForkExecutor", "main"]


def _child(spec: ExecutionSpec) -> int:
    """A forked child's task: Flower's ClientApp runtime for ``spec.token``; the exit status."""
    from flwr.supercore.exit import exit_handler
    from flwr.supernode.runtime.run_clientapp import run_clientapp

    # The parent's exit handlers (its Runtime API client) are not the child's to run.
    del exit_handler.registered_exit_handlers[:]
    try:
        run_clientapp(runtime_api_address=spec.runtime_api_address, token=spec.token, insecure=spec.insecure,
                      certificates=validate_and_resolve_root_certificates(spec.root_certificates_path,
                                                                          spec.insecure),
                      parent_pid=spec.parent_pid, runtime_dependency_install=spec.runtime_dependency_install)
        return 0
    except SystemExit as e:  # run_clientapp ends with flwr_exit
        return e.code if isinstance(e.code, int) else 1
    except BaseException:  # noqa: B036 - the child must never return into the parent's loop
        traceback.print_exc()
        return 1


class ForkExecutor:
    """Flower's executor interface: ClientApp tasks run in children forked from this process."""

    def __init__(self):
        self.children: set[int] = set()

    def get_eligible_capacity(self, supported_task_types, *, insecure=False, root_certificates_path=None):
        del insecure, root_certificates_path
        return {t for t in supported_task_types if t == TaskType.CLIENT_APP}, set()

    def wait_for_capacity(self, task_type=None, *, fab_hash=None, insecure=False, root_certificates_path=None):
        del task_type, fab_hash, insecure, root_certificates_path

    def launch(self, spec: ExecutionSpec) -> LaunchResult:
        if spec.task_type != TaskType.CLIENT_APP:
            return LaunchResult.failed(f"this SuperExec runs ClientApps only, not {spec.task_type}")
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                code = _child(spec)
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        self.children.add(pid)
        return LaunchResult.accepted()

    def reconcile(self) -> None:
        """Reap the children that have exited."""
        for pid in list(self.children):
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                done = pid
            if done:
                self.children.discard(pid)

    def close(self) -> None:
        self.reconcile()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runtime-api-address", required=True, help="the SuperNode's Runtime API (its --host:--port)")
    p.add_argument("--insecure", action="store_true", help="the Runtime API is plain HTTP (a SuperNode without "
                                                           "--ssl-certfile)")
    p.add_argument("--root-certificates", default=None, help="CA of the Runtime API's certificate")
    p.add_argument("--parent-pid", type=int, default=None, help="exit when this process (the SuperNode) exits")
    p.add_argument("--path", action="append", default=[], help="a folder to import from (the app's)")
    p.add_argument("--preload", nargs="*", default=[], help="modules to import before the first task")
    p.add_argument("--warm-up", default=None, help="module:function to call once before the first task")
    p.add_argument("--ready-file", default=None, help="a file to create once warm (for tools that wait on it)")
    a = p.parse_args(argv)
    for folder in reversed(a.path):
        sys.path.insert(0, os.path.abspath(folder))
    for module in a.preload:
        importlib.import_module(module)
    if a.warm_up:
        from federation.flower.client_app import load_ref

        load_ref(a.warm_up)()
    if a.ready_file:
        with open(a.ready_file, "w") as f:
            f.write(str(os.getpid()))
    executor = ForkExecutor()
    _superexec.get_executor = lambda *args, **kwargs: executor
    _superexec.run_superexec(runtime_api_address=a.runtime_api_address, insecure=a.insecure,
                             root_certificates_path=a.root_certificates, parent_pid=a.parent_pid)


if __name__ == "__main__":
    main()
