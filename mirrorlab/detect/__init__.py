"""Detection stage: checkerboard corners, the mirror's rim (its image centre) and coloured LEDs in catadioptric
images."""

from .chessboard import ORDERINGS, BoardDetection, board_orderings, detect_board, order_like
from .leds import LedDetection, detect_led
from .rim import RimFit, detect_rim

__all__ = ["BoardDetection", "detect_board", "ORDERINGS", "board_orderings", "order_like", "RimFit", "detect_rim",
           "LedDetection", "detect_led"]
