"""The command lines: ``hubotd`` (the robot side, :mod:`hubotd.cli.hubotd`) and ``hubot`` (the
client side, over Zenoh only, :mod:`hubotd.cli.hubot`). One module per command group."""
