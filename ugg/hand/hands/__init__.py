"""The built-in hands; importing this package registers them (cheap: nothing is parsed)."""

from ugg.hand.hands import leap, shadow  # noqa: F401
