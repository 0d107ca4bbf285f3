"""The multi-rate closed-loop simulation: plant, sensors, loop and its log.

- :mod:`vampc.sim.plant`: the :class:`Plant` interface and the Pinocchio plant.
- :mod:`vampc.sim.sensors`: the force sensor and the camera's frame sampling.
- :mod:`vampc.sim.loop`: :func:`simulate`, the 1 kHz loop.
- :mod:`vampc.sim.log`: :class:`Log`, its CSV writer and reader.
"""
