"""Detection stage: checkerboard corners and the mirror's rim (its image centre) in catadioptric images."""

from .chessboard import ORDERINGS, BoardDetection, board_orderings, detect_board, order_like
from .rim import RimFit, detect_rim

__all__ = ["BoardDetection", "detect_board", "ORDERINGS", "board_orderings", "order_like", "RimFit", "detect_rim"]
