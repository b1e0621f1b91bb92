#!/bin/bash
# R128b: R128 + 8000 steps of B3's objective at 1e-4 (16,000 in all), then scored (resumable)
exec "$(dirname "$0")/../steps.sh" 128 R128b-steps 53
