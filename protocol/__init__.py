"""The HLC<->LLC serial protocol: framing, message catalog, codecs, link supervision.

Arrives with issue 3; the package exists now so the layout and the import paths are fixed.
"""
