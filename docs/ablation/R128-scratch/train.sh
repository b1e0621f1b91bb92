#!/bin/bash
# R128: training when session 22 ended, not yet scored (about 53 min alone)
exec "$(dirname "$0")/../scratch.sh" 128 R128-scratch
