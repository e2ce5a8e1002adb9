"""cacto-pendulum: a damped pendulum system and a tip-target cost, as a third-party cacto plugin."""

__version__ = "0.1.0"
