from __future__ import annotations

from pathlib import Path

import pytest

from cli.certs import CertError, make_dev_pki, make_signing_keys, openssl_path
from tests.deploy.split import render_configs


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A development CA, the role certificates and the signing keys of ``aft-handover certs`` (needs
    openssl)."""
    try:
        openssl_path()
    except CertError as exc:
        pytest.skip(str(exc))
    out = tmp_path_factory.mktemp("certs")
    make_dev_pki(out)
    make_signing_keys(out)
    return out


@pytest.fixture(scope="session")
def configs(pki: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped ``deploy/*.json5`` pointed at the test certificates."""
    return render_configs(pki, tmp_path_factory.mktemp("configs"))
