"""The CPU speed paths: the math files' values (modules/network.py, experts.py, heads.py, mixing.py), faster.

Every shortcut and the batch sizes it starts or stops at is one field of FastPaths (settings.py);
FastMooreNetwork (network.py) chooses them once when it is built and runs the plain math on
accelerators. Each path has an exactness test against the plain forward (tests/test_modules.py,
tests/test_numpy_network.py): conv.py (the experts' convolutions), heads.py (grouped heads),
mixing.py (the compiled mix), distinct.py (repeated rows once), numpy_network.py (the env
runners' forward in numpy).
"""
