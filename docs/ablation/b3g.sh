#!/bin/bash
# Row B3g, shipped from session 30 (74dad92), as runs/b3g-export (row B3i starts there).
exec bash "$(dirname "$0")/shipped.sh" 74dad92 runs/b3g-export
