"""The long jobs a worker process can run, by name: the fit, the two experiments, the
transfer-model build with Embree, and the worker's self-test.

The registry lives here, above the packages that define the tasks, so :mod:`.worker` names
none of them. A task is ``task(args, report) -> result`` with plain-data ``args`` and result.
"""
from __future__ import annotations


def load() -> dict:
    """The registry {name: task}.

    Imported here rather than at the top: the worker calls this after it has put the job's
    ``sys.path`` (Blender's site-packages, with numpy, scipy and h5py) in place, and before it
    reports ready, so a missing dependency is reported as "cannot import its task".
    """
    from .experiments.experiment_jobs import qualitative_task, quantitative_task
    from .fitting.running.progress import fit_task
    from .prt.transfer_model import build_task
    from .worker.selftest import selftest_task
    return {"fit": fit_task, "quantitative": quantitative_task, "qualitative": qualitative_task,
            "transfer_model": build_task, "selftest": selftest_task}
