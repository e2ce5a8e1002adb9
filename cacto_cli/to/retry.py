"""When a TO phase tries a problem again, and when it gives up: the retry policy of every executor.

- a warm-started problem that failed (diverged rollout, failed solve, timeout) is solved again from
  the naive warm start when the phase asks for the fallback, once;
- a problem whose worker died under it is sent again once (the worker may have been killed from
  outside, or lost with its node); the second death is the problem's failure;
- a phase whose workers died more than :func:`death_budget` times cannot finish.
"""

from __future__ import annotations

from cacto_cli.to.engine import SolveResult
from cacto_cli.to.tasks import Job

#: Worker deaths under one problem after which it counts as failed (``Worker_Died``).
DEATHS_PER_PROBLEM = 2


def wants_fallback(job: Job, result: SolveResult, fallback: bool) -> bool:
    """Whether a finished attempt is followed by the same problem from the naive warm start."""
    return not result.success and fallback and job.first is None and job.task.has_warm_start


def fallback_job(job: Job, result: SolveResult) -> Job:
    """The naive-warm-start attempt of a job whose warm-started ``result`` failed."""
    return Job(job.index, job.task.naive(), first=result)


def resubmit_after_death(job: Job) -> bool:
    """Count a worker's death under ``job``; True when the job goes again, False when it has failed."""
    job.deaths += 1
    return job.deaths < DEATHS_PER_PROBLEM


def death_budget(workers: int) -> int:
    """Worker deaths one phase survives: beyond that, something kills every worker it starts."""
    return 2 * workers + 2
