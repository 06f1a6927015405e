"""What the CLI's simulation sub-commands run (application layer): each function takes the
settings ``optistate <command>`` resolved (:func:`optistate_env.cli.resolve_config`), runs the
simulations and returns what the CLI prints and reports (the table's lines and rows, or the
metrics); ``fit-noise`` and ``evaluate`` also write their files to ``out``. The CLI only parses,
dispatches and prints.

- :func:`~optistate_env.commands.simulate.simulate`: ``optistate simulate``;
- :func:`~optistate_env.commands.walk.walk`: ``optistate walk``;
- :func:`~optistate_env.commands.fit_noise.fit_noise_runs`: ``optistate fit-noise``;
- :func:`~optistate_env.commands.evaluate.evaluate_terrains`: ``optistate evaluate`` on fresh runs.
"""
