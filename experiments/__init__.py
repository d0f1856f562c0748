"""The paper's studies (``sb3-wp reproduce``, ``sb3-wp compare``): they use the library, which never imports them.

Run from a source checkout; not installed with the package.
"""
