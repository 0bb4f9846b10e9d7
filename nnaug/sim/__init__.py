"""The simulation: the blocks fused into one sampled system (:mod:`~nnaug.sim.fuse`), the per-sample work
(:mod:`~nnaug.sim.stepper`, run by an engine of :mod:`~nnaug.sim.engines`), the driver that runs a schedule
in chunks (:mod:`~nnaug.sim.driver`) and its result (:mod:`~nnaug.sim.trajectory`)."""
