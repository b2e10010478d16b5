"""The fork server of a campaign's LocalCluster workers, started as early as the command starts.

In the ``bench`` process itself (``bench campaign`` from the command line), the LocalCluster's
workers are forked from multiprocessing's fork server (Dask's
``distributed.worker.multiprocessing-method = "forkserver"``): a fresh process, with no thread,
that imports :data:`PRELOAD` once, after which each worker is a fork of it, in a fraction of the
CPU time of a spawned worker that imports Dask anew. :func:`start` launches it before the client
has imported anything heavy, so that its imports run on another core while the client imports
Dask and expands the matrix. A fork server lives as long as the process that started it: a
campaign run inside another program (a test calling ``bench.cli.main``) does not start one, and
its workers are spawned, as Dask does by default. Light on purpose: only ``multiprocessing``.

A command that then stops (a bad campaign file) leaves nothing running: the fork server ends as
soon as it is done importing and sees that the process that started it is gone.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.forkserver

#: what the fork server imports before it forks a worker: Dask and the campaign's worker side
PRELOAD = ("distributed", "distributed.nanny", "bench.campaign.dask_fanout")


def configure() -> None:
    """Make :data:`PRELOAD` the fork server's imports, in place of Dask's own list (its optional
    packages, pandas among them: a worker needs none of them, and Dask would import them in the
    client first to see whether they are installed)."""
    multiprocessing.get_context("forkserver").set_forkserver_preload(list(PRELOAD))
    try:
        import distributed.utils
    except ImportError:  # the campaign then says what is missing
        return
    # Dask sets its list once per process, at the first worker, unless this says it did
    distributed.utils._forkserver_preload_set = True


_started = [False]


def start() -> None:
    """Launch the fork server now (it imports :data:`PRELOAD` meanwhile); only in a process
    that ends when its command does."""
    multiprocessing.get_context("forkserver").set_forkserver_preload(list(PRELOAD))
    multiprocessing.forkserver.ensure_running()
    _started[0] = True


def started() -> bool:
    """True once :func:`start` ran in this process: the LocalCluster forks its workers."""
    return _started[0]
