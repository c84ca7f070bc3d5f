"""`clarke certs`: the CA, the hosts' certificates and keys, and the users' credentials of the security profile.

:mod:`certificates.certs` writes them; the roles and the access control they serve are
:mod:`common.security` (docs/security.md).
"""
