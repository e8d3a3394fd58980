"""What octo-ftc needs to know of ArduPilot, as pure data and functions: its thrust curve
(PWM to thrust and back), its frame tables (motor numbering), and the factors of the Lua
mixer octo-ftc switches (docs/ardupilot.md). Imports nothing but numpy and ``mixers``.
"""

__all__ = ["curve", "factors", "frames", "lua"]
