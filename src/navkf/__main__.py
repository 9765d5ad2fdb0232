"""``python -m navkf`` = the ``navkf`` command."""

from navkf.cli import main

if __name__ == "__main__":  # a spawned worker process (--jobs) imports this module too
    main()
