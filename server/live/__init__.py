"""Live teleoperation: per-participant sessions, scene streaming and the input channel.

* :mod:`.contract`: :class:`~server.live.contract.SessionHandle`, the interface every session
  implements (the web layer and the manager call nothing else); :mod:`.trial`: the
  :class:`~server.live.trial.TrialSpec` a session loads and the
  :class:`~server.live.trial.TrialResult` it hands on; :mod:`.snapshot`: its typed HUD state.
* :mod:`.session`: :class:`~server.live.session.LiveSession`, a session in this process (lifecycle,
  trial control, interruptions, the tick and its pacing thread), with :mod:`.loaded` (the loaded
  trial), :mod:`.pacing`, :mod:`.latency` and :mod:`.recording` (demonstrations) beside it;
  :mod:`.worker`: the same session in a child process; :mod:`.manager`: the app's sessions.
* :mod:`.input`, :mod:`.streaming`, :mod:`.frames`, :mod:`.geometry`, :mod:`.proxy`: the input
  channel, the viser scene stream and the viewer relay.

A new kind of session host (a Ray actor, say) implements ``SessionHandle`` and is added to
``tests/test_live_contract.py``'s implementations; nothing above this package changes.

Sessions tick on :class:`server.control.pacing.TickScheduler`; ``measure.py`` has the percentile and
load helpers that the realtime pilot and the benchmarks (:mod:`server.bench`) share.
"""
