"""Thesis-style tables and figures from run directories (``lcer report``)."""
