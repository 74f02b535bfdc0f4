"""Social partners: the contract every partner implements (:mod:`~hme.partners.protocol`), the simulated
Fetch partner (:mod:`~hme.partners.simulated`), the maze partner (:mod:`~hme.partners.maze`), a person
through a web page (:mod:`hme.partners.human`), and the registry that builds the one a run's
``partner.kind`` names (:mod:`~hme.partners.registry`)."""
