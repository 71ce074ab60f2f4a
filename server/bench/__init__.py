"""Benchmarks: measurements, not tests; each prints JSON (``benchmarks/README.md`` has the figures).

* :mod:`server.bench.control`: the control loop against raw physics, paced as a live session
  (``teleop-study bench``);
* :mod:`server.bench.live`: streaming cost, concurrent sessions at 100 Hz and input latency, against
  the whole app served on loopback (``bench-stream``, ``bench-sessions``, ``bench-latency``);
* :mod:`server.bench.pilot`: the realtime pilot against ``teleop-study serve`` in its own process
  (``bench-pilot``).

This package sits above every production layer (it builds the app); nothing in the production
layers imports it. The helpers it shares with the realtime pilot live in :mod:`server.live.measure`.
"""
