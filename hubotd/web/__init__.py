"""The evaluation page: a browser front end to a running ``hubotd`` that scores the trials'
candidates, shows the robot and (for operators) commands it. :mod:`~hubotd.web.server` is its
server, a Zenoh client through :mod:`hubotd.client`; ``static/`` holds the page's assets (plain
HTML, JS and CSS, package data found with :mod:`importlib.resources`). ``docs/web.md``.
"""
