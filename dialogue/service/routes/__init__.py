"""One router per resource of the API.

- `ops`: /health and /ready;
- `page`: the web page at / (its files are mounted under /static by the app);
- `domains`: the shipped domains;
- `sessions`: create, list, read and delete sessions, and read their event logs;
- `turns`: what changes a session: chat messages, robot observations, answers;
- `belief`: what the robot believes now: the proposal, ranked questions, the belief.
"""

from fastapi import APIRouter

from dialogue.service.routes import belief, domains, ops, page, sessions, turns

ROUTERS: tuple[APIRouter, ...] = (
    ops.router,
    page.router,
    domains.router,
    sessions.router,
    turns.router,
    belief.router,
)

__all__ = ["ROUTERS"]
