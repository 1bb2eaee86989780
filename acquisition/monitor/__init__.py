"""A live campaign monitor in the browser (issue 16).

* :mod:`~acquisition.monitor.events`: the event model, the runner's observer interface and
  the state the events add up to;
* :mod:`~acquisition.monitor.publisher`: the runner's live event stream over ZMQ (PUB plus a
  snapshot socket for late joiners), with summaries computed in niced worker processes;
* :mod:`~acquisition.monitor.summaries`: received power, decimated spectrum, range-angle
  charts and RSRP matrices from the run directory, by processing's own functions;
* :mod:`~acquisition.monitor.replay`: the same events from a run directory on disk;
* :mod:`~acquisition.monitor.server`: the page (aiohttp, Server-Sent Events, shipped assets);
* :mod:`~acquisition.monitor.cli`: ``run_campaign.py monitor`` and ``--monitor``.

The monitor only reads: nothing in it can command an instrument.
"""
