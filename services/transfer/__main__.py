from services.transfer.service import TransferService
from shared.service import run_service

if __name__ == "__main__":
    run_service(TransferService)
