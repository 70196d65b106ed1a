"""Detection stage: checkerboard corners in catadioptric images."""

from .chessboard import ORDERINGS, BoardDetection, board_orderings, detect_board, order_like

__all__ = ["BoardDetection", "detect_board", "ORDERINGS", "board_orderings", "order_like"]
