"""The physics every other layer builds on: paint over a base (Kubelka-Munk, Eq. 1, and the
sRGB transfer curve), the gun's timed nozzle poses (Eq. 4), the spray guns (Eq. 5) and the
film they deposit (Eq. 6).

Modules: :mod:`~spcp.physics.kubelka_munk`, :mod:`~spcp.physics.color`,
:mod:`~spcp.physics.trajectory`, :mod:`~spcp.physics.guns`, :mod:`~spcp.physics.deposition`,
:mod:`~spcp.physics.spacing` (a cloud's point spacing).
"""
