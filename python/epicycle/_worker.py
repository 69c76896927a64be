"""The reader worker the library starts per archive (``python -m epicycle._worker
__read-worker FILE LAYOUT``): it reads the archive and streams its records to the parent."""

import sys

from epicycle._epicycle import _serve_reader

if __name__ == "__main__":
    _serve_reader(sys.argv[1:])
