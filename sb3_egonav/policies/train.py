"""Deprecated: moved to :mod:`sb3_egonav.pipelines.train_policy` (this name goes in the next release)."""

from sb3_egonav._deprecated import moved_module

__getattr__ = moved_module(__name__, "sb3_egonav.pipelines.train_policy")
