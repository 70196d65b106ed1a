"""Detection stage: checkerboard corners in catadioptric images."""

from .chessboard import BoardDetection, detect_board

__all__ = ["BoardDetection", "detect_board"]
