"""The bottom layer every other package imports downward: run configs and ``--set`` overrides
(:mod:`~hme.config.run`), the ``partner`` section (:mod:`~hme.config.partner`), which trainer kinds exist
(:mod:`~hme.config.registry`), named presets (:mod:`~hme.config.presets`) and plugin loading
(:mod:`~hme.config.plugins`). Nothing here imports torch, MuJoCo or a trainer."""
