"""`stagecraft eval` and `stagecraft demo`: the closed loop, measured."""
