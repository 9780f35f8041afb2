"""The Zenoh API: the daemon's server (:mod:`~hubotd.api.server`), its payload codec
(:mod:`~hubotd.api.payloads`), the loopback-only session config (:mod:`~hubotd.api.session`) and
camera frames over Zenoh (:mod:`~hubotd.api.camera`). Keys and payloads: ``docs/api.md``.
"""
