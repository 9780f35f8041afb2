"""The client side of the Zenoh API as a library: what the ``hubot`` command line, the evaluation
page (:mod:`hubotd.web`) and any other front end use to reach a running ``hubotd``.

One module per concern: :mod:`~hubotd.client.connection` (which daemon, its sessions, keys,
queries and errors), :mod:`~hubotd.client.commands` (the ``cmd/<verb>`` queries),
:mod:`~hubotd.client.status` (the robot on one screen: the latest state, its snapshot and its
text), :mod:`~hubotd.client.faults` (every joint's problem in words),
:mod:`~hubotd.client.evaluate` (following the trials and scoring their candidates),
:mod:`~hubotd.client.keyboard` (the keyboard client's scoring: the keys a person types, the loop
over them) and :mod:`~hubotd.client.record` (a client's recording of the key space into MCAP).
Nothing here parses a command line or prints: the front ends do that (the keyboard client hands
its lines to theirs), and choose the exit codes. Keys and payloads: ``docs/api.md``.
"""
