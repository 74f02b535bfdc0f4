"""GANGSTR on Fetch Manipulate, read top to bottom: start distribution (:mod:`~hme.fetch.starts`), social
episodes (:mod:`~hme.fetch.social`), rollouts (:mod:`~hme.fetch.episodes`), evaluation
(:mod:`~hme.fetch.evaluation`), the trainer (:mod:`~hme.fetch.trainer`) and its overlapped cycle loop
(:mod:`~hme.fetch.overlap`), diagnostics and discoveries, then its presets and report sections.
The simulator itself is :mod:`hme.envs.fetch_manipulate`."""
