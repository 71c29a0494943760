"""Parameter checks shared by every block, so that all of them word their errors the same way."""

import numbers

__all__ = ["check_int", "check_real", "check_bool", "check_clock_hz", "check_choice"]


def check_int(name, value, *, minimum=None, maximum=None):
    """Check that ``value`` is an integer within ``[minimum, maximum]`` and return it.

    Raises
    ------
    TypeError
        If ``value`` is not an integer (``bool`` is rejected too).
    ValueError
        If ``value`` is out of range.
    """
    if not isinstance(value, int) or isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, not {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, not {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be at most {maximum}, not {value}")
    return value


def check_real(name, value, *, positive=False, minimum=None, maximum=None):
    """Check that ``value`` is a finite real number within range and return it as a float.

    Raises
    ------
    TypeError
        If ``value`` is not a real number.
    ValueError
        If ``value`` is not finite or is out of range.
    """
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise TypeError(f"{name} must be a real number, not {value!r}")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{name} must be finite, not {value}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be positive, not {value}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, not {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be at most {maximum}, not {value}")
    return value


def check_bool(name, value):
    """Check that ``value`` is a ``bool`` and return it.

    Raises
    ------
    TypeError
        If ``value`` is not a ``bool``.
    """
    if not isinstance(value, bool):
        raise TypeError(f"{name} must be a bool, not {value!r}")
    return value


def check_clock_hz(value):
    """Check that ``value`` is a positive whole number of hertz and return it as an ``int``.

    Raises
    ------
    TypeError
        If ``value`` is not a real number.
    ValueError
        If ``value`` is not positive or not a whole number.
    """
    value = check_real("Clock frequency", value, positive=True)
    if value != int(value):
        raise ValueError(f"Clock frequency must be a whole number of hertz, not {value}")
    return int(value)


def check_choice(name, value, choices):
    """Check that ``value`` is one of ``choices`` and return it.

    Raises
    ------
    ValueError
        If it is not.
    """
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, not {value!r}")
    return value
