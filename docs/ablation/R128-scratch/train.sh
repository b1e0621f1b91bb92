#!/bin/bash
# R128: a fresh 128 px network, 8000 steps of B3's objective, then scored (resumable)
exec "$(dirname "$0")/../scratch.sh" 128 R128-scratch
