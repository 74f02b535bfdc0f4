"""A person as the social partner, through a web page served by the run (docs/human_partner.md).

:mod:`hme.config.partner` (the ``partner`` section) is light; :mod:`hme.partners.human.broker`
(queries, waits, fallback, log) needs nothing beyond the standard library;
:mod:`hme.partners.human.server` imports FastAPI and uvicorn (the ``human`` extra) and is imported only
when a run has a human partner.
"""
