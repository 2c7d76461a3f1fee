"""Experiment design: beliefs (`belief`), candidate experiments (`candidates`), their
expected information (`design`) and its plot.
"""
