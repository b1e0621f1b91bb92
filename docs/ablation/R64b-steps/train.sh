#!/bin/bash
# R64b: R64 + 8000 steps of B3's objective at 1e-4 (16,000 in all), then scored (resumable)
exec "$(dirname "$0")/../steps.sh" 64 R64b-steps 24.3
