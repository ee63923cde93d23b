"""``uwrange view``: measure points and lengths by clicking, in a local web page.

:mod:`session` (the frames, calibration and measurement list, no web code), :mod:`store`
(the list saved atomically after each change), :mod:`epipolar` (where a left pixel's match
can be in the raw right image), :mod:`server` (the token-protected standard-library HTTP
server) and ``static/`` (the page: plain HTML, CSS and JavaScript, no build step).
"""

from uwrange.view.server import ViewServer
from uwrange.view.session import SessionStopping, ViewSession, ViewSettings
from uwrange.view.store import MeasurementStore

__all__ = ["MeasurementStore", "SessionStopping", "ViewServer", "ViewSession", "ViewSettings"]
