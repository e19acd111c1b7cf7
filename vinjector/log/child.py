"""Starting the log's child processes (the writer, its trace stage) on this same vinjector.

``python -m module`` puts the current directory first on ``sys.path``, ahead of
``PYTHONPATH``: run from a directory holding another vinjector checkout (a user's own
clone, an older release being compared), the child imported that one, so the log was
written by code other than the device's. The child is started with ``-c`` instead, which
replaces that first entry with the directory this package was imported from before it
imports anything of ours.
"""

from __future__ import annotations

import os
import sys

# the directory that holds the ``vinjector`` package this process runs
PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def module_command(module: str) -> tuple[list[str], dict[str, str]]:
    """``(argv, env)`` that run ``module`` as ``__main__`` in a child Python importing the
    same vinjector as this process (``PYTHONPATH`` carries it on to the child's own
    children)."""
    code = (f"import sys; sys.path[0] = {PACKAGE_ROOT!r}; import runpy; "
            f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)")
    env = dict(os.environ)
    env["PYTHONPATH"] = PACKAGE_ROOT + (os.pathsep + env["PYTHONPATH"]
                                        if env.get("PYTHONPATH") else "")
    return [sys.executable, "-c", code], env
