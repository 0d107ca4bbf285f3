"""The models vampc controls and simulates: robot, camera, features, contact, references.

Data flow: ``model -> sim -> controllers -> analysis -> viz -> cli``. Nothing here imports from a
later stage. Modules:

- :mod:`vampc.model.robot`: :class:`RobotModel` on Pinocchio (Eq. 1, Eq. 29).
- :mod:`vampc.model.camera`: pinhole camera and interaction matrices (Eq. 2-4).
- :mod:`vampc.model.features`: point features, their Jacobian and drift (Eq. 5-8).
- :mod:`vampc.model.contact`: unilateral spring-damper planes (Eq. 10).
- :mod:`vampc.model.references`: desired path and force command (Eq. 31).
- :mod:`vampc.model.mismatch`: the controller's models made off the truth's (model mismatch).
"""
