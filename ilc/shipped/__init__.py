"""Files the workbench ships beside its code, for an installed (non-editable) package.

In a wheel, ``ilc.shipped.campaigns`` is the repository's ``campaigns/``
folder (the shipped campaigns and ``moulds/``) and ``ilc.shipped.modelica``
its ``modelica/`` folder (the plant's Modelica package, from which the
default FMU is built): ``pyproject.toml`` maps them there, so the folders at
the repository root stay the one source.  In a source tree these
sub-folders do not exist; :mod:`ilc.paths` then uses the root's folders.
"""
