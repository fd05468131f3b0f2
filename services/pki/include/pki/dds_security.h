// DDS Security (OMG DDS-Security 1.1) documents for Cyclone DDS's builtin plugins (Debian's
// libddsc0debian ships them), signed by the fleet CA of pki/pki.h, which is both the identity CA
// (it issued every participant's certificate) and the permissions CA (it signs these documents).
// deploy/dds/secure.xml is the Cyclone profile that loads the plugins with these files.
//
// On disk, beside the certificates:
//   DIR/pki/dds/governance.p7s          the domain's rules: every participant authenticated
//                                       (none without a certificate of the CA), discovery,
//                                       liveliness and data encrypted, read and write access
//                                       control on every topic
//   DIR/pki/dds/NAME.permissions.p7s    what certificate NAME may publish and subscribe to
// Both are S/MIME (PKCS#7, detached, text/plain) over the XML, as Cyclone verifies them; the XML
// is kept beside each (.xml) for people to read.
//
// What a role may do (topics "erz/fleet/<preset>", common/dds.h):
//   robot    publish robot_state, camera_frame, episode_chunk, mission_status, game_status,
//            and subscribe to teleop_command, mission_command, game_command, chunk_ack, only
//            in its own partition "robot/NAME" (common/dds.h: every robot-scoped sample travels
//            in its robot's partition), so it can neither create a writer for another robot's
//            partition nor read another robot's commands; a fleet-wide reader of a service drops
//            a sample whose robot_id is not its writer's partition's robot (common/dds.h
//            Reader), so robot NAME cannot speak for another robot. It subscribes to
//            model_release in the default partition.
//   service  publish and subscribe to every topic, in every partition and the default one.
#pragma once

#include <filesystem>
#include <string>

namespace erz::pki {

// Writes DIR/pki/dds/governance.p7s (and .xml), replacing an older one, and returns its path.
// Throws NoCaError without a CA, PkiError when the CA's files are unusable, std::runtime_error
// naming the path when a file cannot be written.
std::filesystem::path WriteDdsGovernance(const std::filesystem::path& data_dir);

// Writes DIR/pki/dds/NAME.permissions.p7s (and .xml) for the certificate DIR/pki/NAME.pem, by
// its role and valid as long as it, replacing an older one; returns its path. Throws as
// WriteDdsGovernance, and PkiError when NAME has no certificate or it names no role.
std::filesystem::path WriteDdsPermissions(const std::filesystem::path& data_dir,
                                          const std::string& name);

}  // namespace erz::pki
