"""Test-suite settings.

The NMPC build functions are evaluated in CasADi's virtual machine here
(``NMPC_VPC_CODEGEN=buffer``): compiling every configuration the suite builds would
cost minutes of C compilation. ``tests/test_codegen.py`` covers the compiled path, with
its own cache directory.
"""

import os

os.environ.setdefault("NMPC_VPC_CODEGEN", "buffer")
