"""``python -m navkf`` = the ``navkf`` command."""

from navkf.cli import main

main()
