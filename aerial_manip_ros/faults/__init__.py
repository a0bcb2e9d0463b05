"""The fault campaign: every fault of the failsafe table injected into the twin, checked.

A fault is a :class:`~aerial_manip_ros.faults.base.FaultCase`: what is injected, the action the
failsafe design expects, and a function that injects it into (a part of) the twin and reports
what it observed (:class:`~aerial_manip_ros.faults.base.Outcome`). The cases of each area live
in one module (``mocap``, ``px4``, ``arm_bus``, ``graph``, ``params``, ``controller``);
:func:`~aerial_manip_ros.faults.registry.all_cases` collects them, ``aerial-manip-faults``
(:mod:`.cli`) runs them and prints the table, and ``test/faults/`` runs each as a test.
"""
