"""Run plumbing shared by every command: command-line helpers and where runs execute.

The lowest floor: it imports no other package of the project.
"""
