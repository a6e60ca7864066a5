# Ship an armpilot model bundle to a fleet: the same steps as tools/deploy, with Ansible's
# inventory, batching and reporting (see docs/shipping.md, "A fleet").
#
#   tar -C models/mine -cf /tmp/mine.tar .        (every file the manifest lists; format 2 adds golden_raw.png)
#   ansible-playbook -i board/ansible/inventory.example.ini board/ansible/deploy-model.yml \
#       -e bundle_tar=/tmp/mine.tar
#
# Per robot: copy the tar, `armpilot install` (validates on the robot; a refused bundle
# changes nothing, so the host just fails), `systemctl reload armpilot`, `armpilot status
# --check --wait`, and on a failed reload or status `armpilot rollback` + reload. Robots go
# in batches (`deploy_batch`, default 25%); a failed batch stops the rollout.
#
# The deploy user must be in group `armpilot` (the store is group-writable, see
# board/debian/postinst) and may use sudo for systemctl. Without the group, set
# armpilot_become_user=armpilot (then Ansible needs pipelining or setfacl on the robots to
# become an unprivileged user).

- name: Deploy an armpilot model bundle
  hosts: "{{ deploy_hosts | default('robots') }}"
  serial: "{{ deploy_batch | default('25%') }}"
  max_fail_percentage: 0
  gather_facts: false
  vars:
    bundle_tar: ""
    armpilot: armpilot
    armpilot_opts: ""
    armpilot_become_user: ""
    reload: true
    wait_s: 30
    remote_tar: "/tmp/armpilot-bundle-{{ 99999999 | random(seed=bundle_tar) }}.tar"

  tasks:
    - name: Check that a bundle tar was given
      ansible.builtin.assert:
        that:
          - bundle_tar | length > 0
        fail_msg: "pass the bundle with -e bundle_tar=/path/to/bundle.tar"
      run_once: true
      delegate_to: localhost

    - name: Install the bundle
      block:
        - name: Copy the bundle tar to the robot
          ansible.builtin.copy:
            src: "{{ bundle_tar }}"
            dest: "{{ remote_tar }}"
            mode: "0644"

        - name: Install (validate on the robot, then activate)
          ansible.builtin.command: "{{ armpilot }} install {{ remote_tar }} {{ armpilot_opts }}"
          become: "{{ armpilot_become_user | length > 0 }}"
          become_user: "{{ armpilot_become_user | default(omit, true) }}"
          register: install
          changed_when: "': now current' in install.stdout"

        - name: Show what was installed
          ansible.builtin.debug:
            msg: "{{ install.stdout_lines | select('match', '^installed ') | list }}"
      always:
        - name: Remove the copied tar
          ansible.builtin.file:
            path: "{{ remote_tar }}"
            state: absent

    - name: Reload and check, roll back on failure
      block:
        - name: Reload the service
          ansible.builtin.systemd:
            name: armpilot
            state: reloaded
          become: true
          when: reload | bool

        - name: Check that the service runs the new bundle
          ansible.builtin.command: >-
            {{ armpilot }} status --check {{ armpilot_opts }}
            {{ ('--wait ' ~ wait_s) if (reload | bool) else '' }}
          register: status
          changed_when: false
      rescue:
        - name: Roll back to the previous bundle
          ansible.builtin.command: "{{ armpilot }} rollback {{ armpilot_opts }}"
          become: "{{ armpilot_become_user | length > 0 }}"
          become_user: "{{ armpilot_become_user | default(omit, true) }}"
          when: install is changed

        - name: Reload after the rollback
          ansible.builtin.systemd:
            name: armpilot
            state: reloaded
          become: true
          when: (reload | bool) and (install is changed)

        - name: Report the failure
          ansible.builtin.fail:
            msg: >-
              {{ inventory_hostname }}: the new bundle failed
              ({{ ansible_failed_result.stderr | default(ansible_failed_result.msg | default('?')) }});
              {{ 'rolled back' if install is changed else 'it was already current, not rolled back' }}
