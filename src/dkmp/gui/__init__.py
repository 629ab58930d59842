"""The surgeon's screen: a local web page (viser) to pick the five landmarks in the point
cloud, see the seven feature vectors and the predicted trajectory with its band, confirm, and
watch the simulated Panda retract (``dkmp gui``; see :mod:`dkmp.gui.app`).

Small modules, each with one job: :mod:`~dkmp.gui.picking` (click ray → cloud point, numpy),
:mod:`~dkmp.gui.state` (the guided landmark sequence), :mod:`~dkmp.gui.trigger` (the page's
confirm), :mod:`~dkmp.gui.drawing` (band, arrows, what the 3-D view shows), :mod:`~dkmp.gui.text`
(what the page says), :mod:`~dkmp.gui.log` (the surgery log), :mod:`~dkmp.gui.sources` (live
surgery or recorded scene), :mod:`~dkmp.gui.app` (the page), :mod:`~dkmp.cli.gui`
(``dkmp gui``), :mod:`~dkmp.gui.browser` and :mod:`~dkmp.gui.tour` (driving it in headless
Chromium).  Only :mod:`~dkmp.gui.app` imports viser; only :mod:`~dkmp.gui.browser` Playwright.
"""
