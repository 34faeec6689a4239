"""Interop check of the sim-plant OPC UA server with Python asyncua (run by python.rs).

Usage: asyncua_check.py URL NS_INDEX MODE USER PASSWORD CERT_DIR SETPOINT HEARTBEAT
MODE is "none" (anonymous) or "sign-and-encrypt" (Basic256Sha256, user/password, a client
certificate generated in CERT_DIR). Reads every tag, writes the setpoint (Double) and the
heartbeat (UInt64), reads them back, and prints one JSON object.
"""

import asyncio
import datetime
import json
import sys

from asyncua import Client, ua

TAGS = [
    "pH_S2", "pH_S1", "DO_S2_percent", "CultureTemperature_C", "Irradiance_W_m2",
    "AirFlow_L_min", "DilutionFlow_L_min", "CO2Flow_L_min", "Level_m",
    "CO2Setpoint_L_min", "Heartbeat", "PlcLocalControl", "PlantClock",
    "ControllerMode", "PolicyVersion", "LastFallbackReason",
]
APP_URI = "urn:phagent:asyncua-check"


def make_cert(cert_dir):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import rsa
    from cryptography.x509.oid import NameOID, ExtendedKeyUsageOID

    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "asyncua-check")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(days=1))
        .not_valid_after(now + datetime.timedelta(days=365))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.UniformResourceIdentifier(APP_URI), x509.DNSName("localhost")]
            ),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=True, key_encipherment=True,
                data_encipherment=True, key_agreement=False, key_cert_sign=False,
                crl_sign=False, encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]
            ),
            critical=False,
        )
        .sign(key, hashes.SHA256())
    )
    cert_path = f"{cert_dir}/asyncua-cert.der"
    key_path = f"{cert_dir}/asyncua-key.pem"
    with open(cert_path, "wb") as f:
        f.write(cert.public_bytes(serialization.Encoding.DER))
    with open(key_path, "wb") as f:
        f.write(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.TraditionalOpenSSL,
                serialization.NoEncryption(),
            )
        )
    return cert_path, key_path


def plain(value):
    if isinstance(value, datetime.datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=datetime.timezone.utc)
        return value.isoformat()
    return value


async def main():
    url, ns, mode, user, password, cert_dir, setpoint, heartbeat = sys.argv[1:9]
    client = Client(url=url, timeout=10)
    client.application_uri = APP_URI
    if mode == "sign-and-encrypt":
        cert_path, key_path = make_cert(cert_dir)
        await client.set_security_string(
            f"Basic256Sha256,SignAndEncrypt,{cert_path},{key_path}"
        )
        client.set_user(user)
        client.set_password(password)
    out = {"mode": mode, "tags": {}}
    async with client:
        nodes = [client.get_node(f"ns={ns};s=Raceway.{t}") for t in TAGS]
        for tag, node in zip(TAGS, nodes):
            dv = await node.read_data_value()
            out["tags"][tag] = {
                "value": plain(dv.Value.Value),
                "type": dv.Value.VariantType.name,
                "status": dv.StatusCode.name,
                "source_time": plain(dv.SourceTimestamp),
            }
        sp_node = nodes[TAGS.index("CO2Setpoint_L_min")]
        hb_node = nodes[TAGS.index("Heartbeat")]
        await client.write_values(
            [sp_node, hb_node],
            [
                ua.DataValue(ua.Variant(float(setpoint), ua.VariantType.Double)),
                ua.DataValue(ua.Variant(int(heartbeat), ua.VariantType.UInt64)),
            ],
        )
        out["setpoint_after"] = await sp_node.read_value()
        out["clock_after"] = plain(await nodes[TAGS.index("PlantClock")].read_value())
        try:
            await nodes[0].write_value(ua.DataValue(ua.Variant(7.0, ua.VariantType.Double)))
            out["read_only_write"] = "Good"
        except ua.UaStatusCodeError as e:
            out["read_only_write"] = type(e).__name__
    print(json.dumps(out))


asyncio.run(main())
