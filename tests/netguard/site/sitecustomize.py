"""Puts the network guard into every Python subprocess started by the test suite."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from netguard.guard import install

install()
