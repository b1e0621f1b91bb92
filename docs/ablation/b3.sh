#!/bin/bash
# Row B3, shipped until session 30, as runs/b3-export (the rows B3b-B3h, B4, B6 and C2 start there).
exec bash "$(dirname "$0")/shipped.sh" 67bf447 runs/b3-export
