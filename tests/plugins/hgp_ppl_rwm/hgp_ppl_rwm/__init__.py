"""Random-walk Metropolis on any ``samplers.base`` Target: the tutorial's plug-in sampler."""

from .rwm import budget_options, init, kernel, make, run, run_frames

__all__ = ["budget_options", "init", "kernel", "make", "run", "run_frames"]
