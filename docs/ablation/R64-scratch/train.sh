#!/bin/bash
# R64: the 64 px control for R128 (24.3 min here, beside the R128 run)
exec "$(dirname "$0")/../scratch.sh" 64 R64-scratch
