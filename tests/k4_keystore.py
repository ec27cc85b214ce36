"""A SROS2 keystore made with openssl, laid out as `ros2 security` lays it out (test helper).

``ros2 security create_keystore KS`` and ``create_enclave KS /E`` write: ``public/`` and
``private/`` (one CA, which is both the identity and the permissions CA), a signed
``enclaves/governance.p7s``, and per enclave ``enclaves/E/{cert,key}.pem`` (the enclave's
identity, CN=/E), its signed ``permissions.p7s`` (everything allowed on every domain) and
links to the governance and the CA certificates.  sros2 is not on PyPI; this writes the same
files with the openssl command line.
"""

from __future__ import annotations

import os
import subprocess

_GOVERNANCE = '''<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains><id_range><min>0</min><max>230</max></id_range></domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
'''

_PERMISSIONS = '''<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{enclave}">
      <subject_name>CN={enclave}</subject_name>
      <validity><not_before>2020-01-01T00:00:00</not_before>
        <not_after>2036-01-01T00:00:00</not_after></validity>
      <allow_rule>
        <domains><id_range><min>0</min><max>230</max></id_range></domains>
        <publish><topics><topic>*</topic></topics></publish>
        <subscribe><topics><topic>*</topic></topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
'''


def _openssl(*args: str) -> None:
    subprocess.run(['openssl', *args], check=True, capture_output=True, timeout=30)


def _sign(cert: str, key: str, src: str, dst: str) -> None:
    _openssl('smime', '-sign', '-text', '-in', src, '-out', dst, '-signer', cert, '-inkey', key)


def make_keystore(root: str, enclaves: list[str]) -> str:
    """Write a keystore at ``root`` with ``enclaves`` (e.g. ``['/k4/simulator']``)."""
    for d in ('public', 'private', 'enclaves'):
        os.makedirs(os.path.join(root, d), exist_ok=True)
    ca_key = os.path.join(root, 'private', 'ca.key.pem')
    ca_cert = os.path.join(root, 'public', 'ca.cert.pem')
    _openssl('ecparam', '-name', 'prime256v1', '-genkey', '-noout', '-out', ca_key)
    _openssl('req', '-new', '-x509', '-sha256', '-key', ca_key, '-out', ca_cert, '-days',
             '3650', '-subj', '/CN=k4_formation test CA')
    for ca in ('identity_ca', 'permissions_ca'):
        os.symlink('ca.key.pem', os.path.join(root, 'private', f'{ca}.key.pem'))
        os.symlink('ca.cert.pem', os.path.join(root, 'public', f'{ca}.cert.pem'))
    governance = os.path.join(root, 'enclaves', 'governance.xml')
    with open(governance, 'w') as fh:
        fh.write(_GOVERNANCE)
    _sign(ca_cert, ca_key, governance, os.path.join(root, 'enclaves', 'governance.p7s'))
    for enclave in enclaves:
        d = os.path.join(root, 'enclaves', enclave.strip('/'))
        os.makedirs(d)
        key, cert, csr = (os.path.join(d, f) for f in ('key.pem', 'cert.pem', 'req.csr'))
        _openssl('ecparam', '-name', 'prime256v1', '-genkey', '-noout', '-out', key)
        _openssl('req', '-new', '-key', key, '-out', csr, '-subj',
                 '/CN=' + enclave.replace('/', '\\/'))
        _openssl('x509', '-req', '-in', csr, '-CA', ca_cert, '-CAkey', ca_key,
                 '-CAcreateserial', '-out', cert, '-days', '3650', '-sha256')
        os.remove(csr)
        links = {'governance.p7s': os.path.join(root, 'enclaves', 'governance.p7s'),
                 'identity_ca.cert.pem': ca_cert, 'permissions_ca.cert.pem': ca_cert}
        for name, target in links.items():
            os.symlink(os.path.relpath(target, d), os.path.join(d, name))
        permissions = os.path.join(d, 'permissions.xml')
        with open(permissions, 'w') as fh:
            fh.write(_PERMISSIONS.format(enclave=enclave))
        _sign(ca_cert, ca_key, permissions, os.path.join(d, 'permissions.p7s'))
    return root
