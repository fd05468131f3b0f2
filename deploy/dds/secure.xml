<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS 0.10 DDS Security profile: authentication, access control and encryption with
     the builtin plugins Debian's libddsc0debian ships, and the fleet CA's files
     (`fleetctl --data DIR pki init | issue NAME | dds NAME...`, services/pki/). Cyclone expands
     the environment variables:
       ERZ_PKI_DIR       the fleet's DIR/pki (ca.pem, NAME.pem, NAME.key, dds/)
       ERZ_DDS_IDENTITY  this participant's certificate NAME (rover-3, fleetd, ...)
     It holds the Security section only: list it after the network profile, e.g.
       CYCLONEDDS_URI=file:///.../loopback.xml,file:///.../secure.xml
     A participant without these files (or with another CA's) is never authenticated, and the
     governance admits no unauthenticated participant: it sees nothing of the fleet's topics. -->
<CycloneDDS>
  <Domain Id="any">
    <Security>
      <Authentication>
        <Library path="/usr/lib/x86_64-linux-gnu/libddsc0debian/libdds_security_auth.so"
                 initFunction="init_authentication" finalizeFunction="finalize_authentication"/>
        <IdentityCA>file:${ERZ_PKI_DIR}/ca.pem</IdentityCA>
        <IdentityCertificate>file:${ERZ_PKI_DIR}/${ERZ_DDS_IDENTITY}.pem</IdentityCertificate>
        <PrivateKey>file:${ERZ_PKI_DIR}/${ERZ_DDS_IDENTITY}.key</PrivateKey>
      </Authentication>
      <AccessControl>
        <Library path="/usr/lib/x86_64-linux-gnu/libddsc0debian/libdds_security_ac.so"
                 initFunction="init_access_control" finalizeFunction="finalize_access_control"/>
        <PermissionsCA>file:${ERZ_PKI_DIR}/ca.pem</PermissionsCA>
        <Governance>file:${ERZ_PKI_DIR}/dds/governance.p7s</Governance>
        <Permissions>file:${ERZ_PKI_DIR}/dds/${ERZ_DDS_IDENTITY}.permissions.p7s</Permissions>
      </AccessControl>
      <Cryptographic>
        <Library path="/usr/lib/x86_64-linux-gnu/libddsc0debian/libdds_security_crypto.so"
                 initFunction="init_crypto" finalizeFunction="finalize_crypto"/>
      </Cryptographic>
    </Security>
  </Domain>
</CycloneDDS>
