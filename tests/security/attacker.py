"""An outsider against a lalb run, with the Zenoh Python client (eclipse-zenoh, the zenoh
crate's version): tests/security.rs runs each attack and checks the run refused it.

    python attacker.py ATTACK ENDPOINT RUN [CREDENTIAL_DIR]

Prints one JSON object: what the attack saw (connected, replies, samples received).
"""

import json
import sys
import time

import zenoh


def config(endpoint, credential):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("connect/timeout_ms", "3000")
    c.insert_json5("connect/exit_on_failure", "true")
    if endpoint.startswith("tls/"):
        tls = "transport/link/tls/"
        if credential is None:
            # TLS without a certificate of the run; the server's is not checked either way.
            c.insert_json5(tls + "verify_name_on_connect", "false")
        else:
            c.insert_json5(tls + "root_ca_certificate", json.dumps(credential + "/ca.crt"))
            c.insert_json5(tls + "enable_mtls", "true")
            c.insert_json5(tls + "connect_certificate", json.dumps(credential + "/cert.pem"))
            c.insert_json5(tls + "connect_private_key", json.dumps(credential + "/key.pem"))
    return c


def replies(session, key, payload=None, count=1, timeout=1.0):
    """Queries `key` `count` times; counts the answers and the bytes that came back."""
    ok, err, size = 0, 0, 0
    for _ in range(count):
        for reply in session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                ok += 1
                size += len(reply.ok.payload.to_bytes())
            else:
                err += 1
    return {"ok": ok, "err": err, "bytes": size}


def main():
    attack, endpoint, run = sys.argv[1:4]
    credential = sys.argv[4] if len(sys.argv) > 4 else None
    k = lambda suffix: f"lalb/{run}/{suffix}"
    out = {"attack": attack}
    try:
        session = zenoh.open(config(endpoint, credential))
    except Exception as e:  # zenoh.ZError: no session
        out.update(connected=False, error=str(e)[:300])
        print(json.dumps(out))
        return
    out["connected"] = True
    if attack == "connect":
        pass
    elif attack == "policy":
        # Forged weights on the policy key, and a fake latest-policy queryable.
        for i in range(20):
            session.put(k("policy"), b"forged weights %d" % i)
        q = session.declare_queryable(k("policy/latest"), lambda query: query.reply(
            k("policy/latest"), b"forged latest"))
        out["latest"] = replies(session, k("policy/latest"), timeout=2.0)
        q.undeclare()
    elif attack == "episodes":
        # 50 deliveries of a made-up episode, as actor 0 and as actor 1.
        out["as_0"] = replies(session, k("episodes/0"), payload=b"episode", count=25)
        out["as_1"] = replies(session, k("episodes/1"), payload=b"episode", count=25)
    elif attack == "sample":
        # Minibatches for anyone: 20 asks for the largest request.
        out["sample"] = replies(session, k("sample"), payload=b"", count=20)
    elif attack == "fake-actor":
        # A liveliness token and an evaluation queryable of an actor that does not exist.
        token = session.liveliness().declare_token(k("alive/actor/99"))
        q = session.declare_queryable(k("eval/99"), lambda query: query.reply(
            k("eval/99"), b"all reached"))
        time.sleep(float(sys.argv[5]) if len(sys.argv) > 5 else 8.0)
        q.undeclare()
        token.undeclare()
    elif attack == "snoop":
        # Everything under lalb/, and every liveliness token, for 3 s.
        seen = []
        s = session.declare_subscriber("lalb/**", lambda sample: seen.append(str(sample.key_expr)))
        alive = session.liveliness().get("lalb/**", timeout=2.0)
        tokens = [str(r.ok.key_expr) for r in alive if r.ok is not None]
        time.sleep(3.0)
        s.undeclare()
        out.update(samples=len(seen), keys=sorted(set(seen))[:10], tokens=tokens[:10])
    elif attack == "eval":
        # Evaluation requests straight to actor 0.
        out["eval"] = replies(session, k("eval/0"), payload=b"request", count=5)
    else:
        raise SystemExit(f"unknown attack {attack}")
    session.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
