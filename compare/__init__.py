"""Experiment-versus-model comparison of thickness movies.

Reads only thickness-movie files (:mod:`moire.movie`); never imports the
producers' internals.
"""
