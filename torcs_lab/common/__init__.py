"""The ground floor: vocabulary shared by every layer of torcs-lab.

- ``config``: the resolved run config (``RunConfig`` and its parts, ``AgentConfig``
  included) and schedules;
- ``records``: what runner, trainer and database exchange (``EpisodeRecord``,
  ``EvaluationRecord``, ``RunContext``, ``Trainer``, ``ExperimentOutline``);
- ``sensors``: the SCR state fields, range finders and observation masks;
- ``control``: the action vector and the control rate.

It imports nothing of torcs_lab above it (``make test`` checks the layers).
"""
