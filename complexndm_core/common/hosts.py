"""Which addresses are this machine, and the settings the app server and its launcher share."""
import ipaddress

LOOPBACK = "127.0.0.1"                     # where every server of the project binds unless the user asks otherwise
HOST_ENV = "COMPLEXNDM_APP_HOST"           # the address `complexndm app --host` asked for (the app reads it)
MAX_UPLOAD_MB = 512                        # the Train page's CSV upload limit


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only: ``localhost`` or a loopback IP."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
