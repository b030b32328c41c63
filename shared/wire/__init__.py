"""Wire models of each service, one module per service; the codec lives in :mod:`shared.messages`."""
