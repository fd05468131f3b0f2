// Sign in: username and password -> a session token (POST /api/v1/login).
import { message, signIn } from '../api';
import { h } from '../dom';

export function loginPage(root: HTMLElement): void {
  const user = h('input', { id: 'username', name: 'username', autocomplete: 'username', required: true });
  const pass = h('input', { id: 'password', name: 'password', type: 'password', autocomplete: 'current-password', required: true });
  const error = h('p', { role: 'alert', class: 'error' });
  const form = h('form', { class: 'login', 'aria-label': 'Sign in' },
    h('h1', {}, 'Sign in'),
    h('label', { for: 'username' }, 'Username'), user,
    h('label', { for: 'password' }, 'Password'), pass,
    h('button', { type: 'submit' }, 'Sign in'), error);
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    error.textContent = '';
    try {
      await signIn(user.value, pass.value);
      location.hash = '#/fleet';
    } catch (e) {
      error.textContent = `Sign-in failed: ${message(e)}`;
    }
  });
  root.append(form);
  user.focus();
}
