"""Long jobs outside Blender's process: a worker process (so Blender's UI loop stays free) and,
for the bakes and the experiments' targets, a Dask cluster (:mod:`.cluster`).

The parent (the add-on inside Blender, or any Python) starts :class:`client.Worker` with a
task name and its arguments (plain data: numbers, strings, lists, dicts, numpy arrays). The
worker — the same interpreter as the parent, with the parent's ``sys.path``, importing only
this ``core`` package (never ``bpy``) — runs the task and streams messages back:

``("ready", pid, python_version)`` once the task's modules are imported;
``("progress", done, total, text, state)`` at most every ``interval`` seconds (``state``: the
task's small plain-data snapshot, or None); then exactly one of ``("result", value)``,
``("stopped", state)`` (after :meth:`client.Worker.stop`: the newest state) or
``("error", one_line_message)``. The worker ends with its task, when asked to stop, and at
once when the parent's end of the pipe closes (the parent quit or was killed).

Tasks are registered by name in :mod:`core.task_registry`, above this package; each is ``task(args, report)`` where
``report(done, total, text, state=None, urgent=False)`` may raise :class:`Stopped`.
"""
