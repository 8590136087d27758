"""The bundled experiment configs, shipped as the package ``hilbridge.configs``.

This folder stays at the top of the checkout where people look for it; pyproject.toml maps it to
``hilbridge.configs`` so that ``importlib.resources`` finds the files in any install
(``hilbridge.config.CONFIG_DIR``). The ``__init__.py`` makes it a regular package: a namespace
package has no single filesystem path.
"""
