"""Shipped policies, installed as package data (found with :mod:`importlib.resources`)."""
