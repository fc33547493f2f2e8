"""See bad_policy.py."""

from bad_policy import make_broken

make = make_broken("make_raises")
