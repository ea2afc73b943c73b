"""What the client hands the dask workers of a study: its files, and how to take a signal.

:class:`Shipment` carries files to the workers through dask, not through a
shared folder. The machines of a cluster seldom share the client's disk. A :class:`Shipment`
is a dask worker plugin that carries the bytes of a few files (a study's
FMUs): the scheduler hands it to every worker, those there now and those that
join or are restarted later, and each worker writes the files once into a
folder of its own local directory, named by the files' digest, removed again
when the plugin is unregistered or the worker closes. Tasks name the files
through :attr:`Shipment.folder`, a small :class:`ShippedFolder` that is the
shipped copy in a worker and the original folder in the client.

The copies keep the originals' modification times, so that a process's
cache keyed by path, time and size (:mod:`cosim.experiments.tasks`) finds
the same copy again when the same files are shipped by the next study.

:class:`IgnoreInterrupts` makes the workers of the command's own cluster
ignore SIGINT and SIGTERM: Ctrl-C in a terminal, and a batch system's or a
container's stop, reach every process of the command's group, and the
command, not each worker, decides what an interrupt does: it cancels the
tasks and kills and closes its cluster's workers (a worker whose parent is
gone exits by itself). A worker left to SIGINT would print its own
traceback, one dying of SIGTERM under the scheduler would have it log the
lost worker.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import threading
from pathlib import Path
from typing import Dict, Tuple

from distributed import get_worker
from distributed.diagnostics.plugin import WorkerPlugin


class ShippedFolder(os.PathLike):
    """Where the files of a :class:`Shipment` are, in the process that asks.

    ``os.fspath`` of it is the worker's copy in a dask worker that has the
    shipment's plugin, and ``origin`` (the client's folder) in any other
    process, so a task given one runs the same in the client and on a worker.
    """

    def __init__(self, name: str, origin: str):
        self.name = name
        self.origin = origin

    def __fspath__(self) -> str:
        try:
            worker = get_worker()
        except ValueError:  # not in a worker: the client's own folder
            return self.origin
        plugin = worker.plugins.get(self.name)
        if plugin is None:
            raise FileNotFoundError(f"worker {worker.address} has no copy of the files of {self.origin} "
                                    f"(plugin {self.name} not registered)")
        return plugin.path

    def __repr__(self) -> str:
        return f"ShippedFolder({self.name!r}, {self.origin!r})"

    def __reduce__(self):
        return ShippedFolder, (self.name, self.origin)


class Shipment(WorkerPlugin):
    """A worker plugin carrying the bytes of ``names`` from the folder ``origin``.

    Parameters
    ----------
    origin : path-like
        The client's folder of the files.
    names : sequence of str
        File names in it.

    Attributes
    ----------
    name : str
        The plugin's name on the cluster, ``flexcosim-files-<digest>``: the
        same files shipped twice are registered once (``idempotent``).
    digest : str
        SHA-256 over the names and contents.
    path : str
        On a worker, after :meth:`setup`: the folder holding the copies.
    """

    idempotent = True

    def __init__(self, origin, names):
        self.origin = str(Path(origin).resolve())
        self.files: Dict[str, Tuple[bytes, int]] = {}
        h = hashlib.sha256()
        for name in sorted(dict.fromkeys(names)):
            path = Path(self.origin) / name
            data = path.read_bytes()
            self.files[name] = (data, path.stat().st_mtime_ns)
            h.update(name.encode() + b"\0" + len(data).to_bytes(8, "little") + data)
        self.digest = h.hexdigest()
        self.name = f"flexcosim-files-{self.digest[:16]}"
        self.path = ""

    @property
    def folder(self) -> ShippedFolder:
        """What a task takes as the files' folder (:class:`ShippedFolder`)."""
        return ShippedFolder(self.name, self.origin)

    @property
    def nbytes(self) -> int:
        """Bytes carried: what every worker receives once."""
        return sum(len(data) for data, _ in self.files.values())

    def setup(self, worker) -> None:
        """Write the files into ``<worker's local directory>/<name>/`` (each in full, then renamed)."""
        folder = os.path.join(worker.local_directory, self.name)
        os.makedirs(folder, exist_ok=True)
        for name, (data, mtime) in self.files.items():
            target = os.path.join(folder, name)
            partial = f"{target}.part{os.getpid()}"
            with open(partial, "wb") as stream:
                stream.write(data)
            os.utime(partial, ns=(mtime, mtime))
            os.replace(partial, target)
        self.path = folder
        self.files = {}  # this worker's copy of the plugin needs the bytes no more

    def teardown(self, worker) -> None:
        """Remove the worker's copies."""
        if self.path:
            shutil.rmtree(self.path, ignore_errors=True)



class IgnoreInterrupts(WorkerPlugin):
    """A worker plugin: the worker process ignores SIGINT and SIGTERM from its setup on (see the module's notes).

    Only for the workers of a cluster the command started and closes itself.
    """

    idempotent = True
    name = "flexcosim-ignore-interrupts"

    def setup(self, worker) -> None:
        """Ignore the two signals in this process (the worker's event loop runs in its main thread)."""
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, signal.SIG_IGN)
