"""The project's benchmarks, one module per figure group, gathered by ``tools/bench``.

Each module has ``measure(quick: bool = False) -> dict`` returning its figures (µs unless the key
says otherwise, medians with p99 where there is a distribution) and, in quick mode, pass/fail of
the ratios it checks against their targets (never an absolute time: machines are shared).
"""
