"""Use cases on top of the storage layer; every mutating call commits before it returns.

One module per use-case family: accounts, studies, enrolment, runs (steps, trials, surveys),
participation (a participant's path through their plan, shared by the pages and the pilots),
export and audit. The HTTP layers (:mod:`server.api`, :mod:`server.web`) and the pilots call these.
"""
