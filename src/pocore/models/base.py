"""The interface that every reference model of pocore follows."""

__all__ = ["Model", "clamp", "saturate"]


class Model:
    """Base of pocore's reference models.

    A model computes in Python what a block computes, bit for bit (the models named after a
    block) or in floating point and SI units (the ``Float…`` models, which state a block's
    algorithm). Every model has the same shape:

    * It is built from what it describes: a bit-exact model from the block itself
      (``TMethodModel(block)`` reads the block's parameters, so the two cannot disagree), a float
      model from the physical parameters of its law.
    * :attr:`STEP` names the unit that one call of :meth:`step` covers: a clock ``"cycle"``, a
      PWM ``"segment"``, a current ``"sample"``, an encoder ``"edge"``, an SPI ``"frame"`` or a
      ``"division"``.
    * :meth:`step` takes the block's inputs for one such unit as arguments and returns what the
      block shows for it.
    * Inputs that the block takes as ports but that a design holds for many steps (gains,
      limits, modes) are the model's *settings*, listed in :attr:`SETTINGS` with their values
      after reset, and changed with :meth:`configure`.
    * :meth:`reset` returns the model to the state after construction, as the block's reset
      does; the settings are kept, as the block's input ports would be.
    """
    #: The unit of one :meth:`step`.
    STEP = None
    #: The settings and their initial values: ``{name: value}``.
    SETTINGS = {}

    def __new__(cls, *args, **kwargs):
        self = super().__new__(cls)
        self._construction = (args, kwargs)
        self._settings = dict(cls.SETTINGS)
        return self

    def __getattr__(self, name):
        # Settings read as attributes; only reached for names that are not set otherwise.
        settings = self.__dict__.get("_settings", {})
        if name in settings:
            return settings[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def configure(self, **settings):
        """Change settings, from the next :meth:`step` on.

        Raises
        ------
        TypeError
            If a name is not one of :attr:`SETTINGS`.
        """
        for name, value in settings.items():
            if name not in self.SETTINGS:
                raise TypeError(f"{type(self).__name__} has no setting {name!r}; its settings "
                                f"are {', '.join(self.SETTINGS) or 'none'}")
            self._settings[name] = value
        return self

    def reset(self):
        """Return to the state after construction, keeping the settings."""
        settings = self._settings
        args, kwargs = self._construction
        self.__init__(*args, **kwargs)
        self._settings = settings

    def step(self, *args, **kwargs):
        """Advance by one :attr:`STEP` and return the block's outputs for it."""
        raise NotImplementedError


def clamp(value, low, high):
    """Return the integer ``value`` limited to ``low`` … ``high``."""
    return max(low, min(high, value))


def saturate(value, width):
    """Return the integer ``value`` limited to the signed ``width``-bit range."""
    limit = 1 << (width - 1)
    return clamp(value, -limit, limit - 1)
