"""
What the benchmarks of ``scripts/`` share; no script of its own.

Each script of ``scripts/`` imports from here (its folder is first on ``sys.path`` when
run as ``.venv/bin/python scripts/<name>.py``), never from another script: :mod:`.cpu`
the CPU time of processes and their trees from ``/proc`` and the machine they run on,
:mod:`.hogs` processes that load a core, :mod:`.floor` the rclpy node that computes
nothing (the floor under a node's CPU share), :mod:`.campaigns` the sparse campaigns'
oracle (every candidate of a search refitted and scored on unseen runs), :mod:`.losses`
a recording's missing messages per topic (a decimated state too).  The
synthetic plants the tests use too are the package's
(:mod:`preisach_ff.experiment.synthetic`), the supervisor trial and the brute-force
relays the tests' (``test/helpers``).
"""
