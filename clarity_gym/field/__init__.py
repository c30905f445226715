"""Fields: the true quantity ``m(p, t)`` a coverage robot measures and the filter's estimate of it.

:mod:`~clarity_gym.field.kernels` (Matérn correlations), :mod:`~clarity_gym.field.kalman` (the per-cell
filter behind the clarity map), :mod:`~clarity_gym.field.stgp` (spatiotemporal-GP truth),
:mod:`~clarity_gym.field.data` (a user's data as the truth), :mod:`~clarity_gym.field.gp` (the correlated
filter over the cells of a grid).
"""
