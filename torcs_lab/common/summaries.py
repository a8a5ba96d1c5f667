"""How results are summarised, the same way in every command and figure."""

SMOOTHING_EPISODES = 20
"""The smoothed return of a run is the mean return of its last this many episodes: in the
progress bar, ``runs``, ``show``, ``compare``, the figures' rolling mean, the claims and the
choice of the ``best`` checkpoint."""
