"""Workflows built on the jaxpix API: the camera gallery now; stability sweeps, assumption
checks and reports as the closed loop lands."""
