"""
The node's side of the recording: a guarded recorder and the writer thread that feeds it.

`RecordingHook` guards a ``BagRecorder``: an OSError is logged and kept for the next
``~/plan_status``, never raised. `RecordingThread` does every disk and YAML operation of the
recording on a thread of its own, so that neither the executor thread (requests) nor the
planner worker waits for the disk. Callers hand it messages (`write`), metadata records
(`add_metadata`) and statuses (`submit_status`); it works through them in groups (group
commit): every item waiting is taken at once, the group's messages are written and synced
(one fsync), then its statuses are built (so that they report a failure of that sync),
written and synced (a second fsync), and only then published, in the order they were
submitted. A client that has received a status can therefore rely on the status and
everything recorded before it being in the MCAP file. ``metadata.yaml`` is rewritten after
the group's statuses are published, when nothing else is waiting (or at least every
`METADATA_PERIOD` seconds under load).

The queue is bounded (`MAX_ITEMS`): an item that does not fit is dropped with a logged,
counted loss (reported in the next status), so a stalled disk cannot exhaust memory; the
recorder itself bounds the bytes it keeps when the disk refuses them (``max_pending_bytes``).
"""

from dataclasses import dataclass
import queue
import threading
import time
import traceback

from ..core.planning.config import NODE_NAME

#: Items that may wait for the writer thread; more are dropped (counted).
MAX_ITEMS = 100_000
#: Items the writer thread takes into one group at most.
GROUP_SIZE = 1000
#: Longest time between two rewrites of metadata.yaml while items keep arriving, s.
METADATA_PERIOD = 1.0


class RecordingHook:
    """
    Guard a recorder: an OSError is logged and kept for the next plan_status, never raised.

    Parameters
    ----------
    recorder : BagRecorder or None
        None: recording is off and every call does nothing.
    logger : rclpy logger
        Where failures are logged.

    """

    def __init__(self, recorder, logger):
        """Wrap `recorder`; see the class docstring."""
        self.recorder, self._logger = recorder, logger
        self._errors, self._lock = [], threading.Lock()

    def call(self, method, *args):
        """Call ``recorder.method(*args)``; return False if it raised OSError."""
        if self.recorder is None:
            return True
        try:
            with self._lock:
                getattr(self.recorder, method)(*args)
        except OSError as error:
            self.fail(f'recording {method} failed: {error}')
            return False
        return True

    def fail(self, text):
        """Log a recording failure (at most every 5 s) and keep it for the next status."""
        self._logger.error(text, throttle_duration_sec=5.0)
        with self._lock:
            self._errors.append(text)

    def take_errors(self):
        """Return the failures since the last call and forget them."""
        with self._lock:
            errors, self._errors = self._errors, []
        return errors

    def close(self):
        """
        Close the recorder; return True if it closed cleanly.

        A failure is logged in full (never throttled): the bag then lacks its summary.
        """
        if self.recorder is None:
            return True
        try:
            with self._lock:
                self.recorder.close()
        except OSError as error:
            self._logger.error(f'closing the recording failed: {error}; read the bag as a '
                               'crashed one, or repair it (cable-balance-replay --repair)')
            return False
        return True


def open_recorder(record_dir, logger, factory=None):
    """
    Open the recording of this node run, or return None (logged) if that is impossible.

    Parameters
    ----------
    record_dir : str
        Parameter ``record_dir``.
    logger : rclpy logger
        Where a failure is logged.
    factory : callable, optional
        ``factory(record_dir, node_name)``; default ``recorder.BagRecorder``.

    Returns
    -------
    BagRecorder or None

    """
    try:
        if factory is None:
            from .recorder import BagRecorder as factory
        recorder = factory(record_dir, NODE_NAME)
    except ImportError as error:
        logger.error(missing_module_text(error))
        return None
    except OSError as error:
        logger.error(f'cannot record to {record_dir}: {error}; planning without recording')
        return None
    logger.info(f'recording to {recorder.bag_path}')
    return recorder


def missing_module_text(error):
    """Return the one line that says what to install for a recording ImportError."""
    module = (getattr(error, 'name', None) or 'mcap').split('.')[0]
    return (f'recording is not available: the Python package {module} is missing ({error}); '
            f'install it (pip install {module}) or start the node with -p record:=false; '
            'planning without recording')


@dataclass
class _Status:
    """A status waiting for its group: `build(errors)` gives (topic, msg, time_ns)."""

    build: object
    publish: object


class RecordingThread:
    """
    Write, sync and publish on a thread of its own; see the module docstring.

    Parameters
    ----------
    hook : RecordingHook
        The guarded recorder (not None inside).
    logger : rclpy logger
        Where dropped items are logged.

    """

    def __init__(self, hook, logger):
        """Start the writer thread."""
        self._hook, self._logger = hook, logger
        self._queue = queue.Queue(MAX_ITEMS)
        self._dropped = 0
        self._last_metadata = time.monotonic()
        self._thread = threading.Thread(target=self._run, name='recorder', daemon=True)
        self._thread.start()

    def write(self, topic, msg, time_ns):
        """Queue one message for the bag."""
        self._put(('write', topic, msg, time_ns))

    def add_metadata(self, name, data):
        """Queue an MCAP Metadata record; it is synced as soon as it is written."""
        self._put(('add_metadata', name, data))

    def submit_status(self, build, publish):
        """
        Queue a status: built, recorded and synced by the writer thread, then published.

        Parameters
        ----------
        build : callable
            ``build(errors)`` with the recording failures of the group (list of str) returns
            (topic, message, time_ns) of the status to record.
        publish : callable
            ``publish(message)``, called after the message is on disk (or failed to be).

        """
        item = _Status(build, publish)
        try:
            self._queue.put_nowait(item)
        except queue.Full:      # the status still goes out: it is what the client waits for
            self._count_drop()
            topic, msg, _ = build([f'recording queue full: {self._dropped} items dropped'])
            publish(msg)

    def stop_soon(self):
        """Let the thread end once it has worked through everything queued so far."""
        self._queue.put(None)

    def join(self, timeout=None):
        """Wait up to `timeout` s (None: as long as it takes) for the end; return if ended."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _put(self, item):
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._count_drop()

    def _count_drop(self):
        self._dropped += 1
        self._hook.fail(f'recording queue full ({MAX_ITEMS} items waiting for the disk): '
                        f'{self._dropped} items dropped so far')

    def _run(self):
        while True:
            group = [self._queue.get()]
            while len(group) < GROUP_SIZE:
                try:
                    group.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            items = [item for item in group if item is not None]
            try:
                self._commit(items)
            except Exception:  # noqa: B902 - a bug here must not end the recording
                self._logger.error('recording thread: internal error:\n'
                                   f'{traceback.format_exc()}')
            if len(items) < len(group):
                self._hook.call('write_metadata')
                return
            now = time.monotonic()
            if self._queue.empty() or now - self._last_metadata > METADATA_PERIOD:
                self._hook.call('write_metadata')
                self._last_metadata = now

    def _commit(self, items):
        """Write a group, sync it, build and sync its statuses, then publish them."""
        statuses, synced = [], True
        for item in items:
            if isinstance(item, _Status):
                statuses.append(item)
            else:
                self._hook.call(*item)
                synced = synced and item[0] == 'write'
        if not statuses:
            if not synced:              # a metadata record: on disk at once
                self._hook.call('sync')
            return
        self._hook.call('sync')
        errors = self._hook.take_errors()
        built = []
        for status in statuses:
            topic, msg, time_ns = status.build(errors)
            self._hook.call('write', topic, msg, time_ns)
            built.append((status, msg))
        self._hook.call('sync')
        for status, msg in built:
            status.publish(msg)
